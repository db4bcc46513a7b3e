"""The MatchAnything pre-training framework in miniature: video pseudo ground truth
(frames, tracks, refinement, outputs), the data engine (homography, depth-warp and video
sources, their mixture, cross-modal stimuli), ELoFTR supervision and losses, and the
training loop. Compute only; the app layer logs and shows it."""
