"""Evaluation over data with ground truth: the file formats (ANHIR, BigWarp, WxBS, JSON),
dataset loaders, the paper-protocol runner and reports."""
