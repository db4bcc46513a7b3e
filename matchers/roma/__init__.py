"""MatchAnything-ROMA: the dense matcher of MatchAnything (He et al. 2025), a RoMa outdoor
model (Edstedt et al., CVPR 2024), written for this project so that the official
``matchanything_roma.ckpt`` and Meta's ``dinov2_vitl14_pretrain.pth`` load into it strictly.

Modules: ``dinov2`` (frozen coarse ViT), ``vgg`` (fine CNN), ``decoder`` (Gaussian process,
embedding decoder, refiners), ``network`` (two-pass symmetric inference to a dense warp),
``sampling`` (threshold-balanced match sampling), ``matcher`` (weights, the Matcher).
"""
