"""The `skelcast` command (the console script, and `python -m skelcast.node`).

SIGINT and SIGTERM are taken over first (node/signals.py), before the command line's imports: those take most
of a second, and a Ctrl-C inside them would be a KeyboardInterrupt traceback.
"""

import signal
import sys

from skelcast.node.signals import PROCESS_SIGNALS, SIGNALS


def main():
    PROCESS_SIGNALS.install()
    from skelcast.node.cli import main as command_line

    code = command_line()
    # The command is done and its files are closed. While the interpreter finalizes it puts the default actions
    # back, so a signal now (the second of two Ctrl-C) would kill the exit and turn status 0 into 130.
    for signum in SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    return code


if __name__ == "__main__":
    sys.exit(main())
