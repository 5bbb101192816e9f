"""Datasets, augmentation, the trainer, checkpoints and ONNX export."""
