"""Learned dynamics models: the ac-RKN (forward + inverse), baselines, data, training, evaluation."""
