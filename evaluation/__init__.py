"""Evaluation over datasets with ground truth: loaders, the paper-protocol runner, reports."""
