"""Landmark ground truth: the store, its formats, and (later) editing, QA and evaluation."""
