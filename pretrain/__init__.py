"""The MatchAnything pre-training framework in miniature: video pseudo ground truth now,
the data engine and training loop later. Compute only; the app layer logs and shows it."""
