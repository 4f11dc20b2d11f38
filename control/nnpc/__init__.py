"""NNPC's predictor: training data from simulated dyads, the LSTM, training, evaluation, real time."""
