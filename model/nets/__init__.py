"""The torch networks: the paper's MHU model, the positions forecaster, the exp-map losses, the RNN baselines and model construction from a config or checkpoint."""
