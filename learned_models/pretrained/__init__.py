"""Shipped pretrained checkpoints (one .pt and one model card .md per model)."""
