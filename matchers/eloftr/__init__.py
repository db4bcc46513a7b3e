"""MatchAnything-ELoFTR: the semi-dense matcher of MatchAnything (He et al. 2025), an
EfficientLoFTR "full" model (Wang et al., CVPR 2024), written for this project so that
the official ``matchanything_eloftr.ckpt`` loads into it strictly.

Provenance: a re-implementation, not a copy, of the model code of the MatchAnything
Hugging Face space (``LittleFrog/MatchAnything``, mirrored as ``MathiasVanGompel/MatchAnything``
at commit 48f422d, ``imcui/third_party/MatchAnything/src/loftr/``; Apache-2.0), itself derived
from ``zju3dv/EfficientLoFTR`` (Apache-2.0). Checked against the official outputs in
``shared/fixtures/reference`` (``tests/test_eloftr.py``). Differences from upstream, none of
which changes the official model's matches:
  - RepVGG branches and the FPN's batch norms fold into single convolutions at load time;
  - the coarse dual softmax runs in blocks and keeps only entries above the threshold, so the
    full (L0, L1) matrix is never held; the fine stage runs in chunks of matches;
  - with few matched cells the FPN runs on their fine windows only, not the full maps;
  - padded images crop the coarse transformer to the valid cells instead of masking them;
  - optional fixed input layers (our models): the gradient-orientation field
    (``"input": "orientation"``), MIND-style self-similarity (``"self_similarity"``), or both
    stacked (``"orientation+self_similarity"``);
  - coordinates are mapped back to original-image pixels in one function (``matcher``).

Modules: ``backbone`` (RepVGG, input layers), ``network`` (transformer, FPN, the model),
``matching`` (coarse and fine matching), ``matcher`` (weights, the Matcher).
"""

from .backbone import OrientationField
from .matcher import (
    CONF_METADATA_KEY,
    DEFAULT_CONF,
    MIN_COARSE_THRESHOLD,
    WEIGHTS,
    ELoFTRMatcher,
    build_model,
)
from .matching import coarse_confidence, fine_windows
from .network import MODEL_CONF, OFFICIAL_OFFSET, ELoFTR

__all__ = [
    "CONF_METADATA_KEY",
    "DEFAULT_CONF",
    "MIN_COARSE_THRESHOLD",
    "MODEL_CONF",
    "OFFICIAL_OFFSET",
    "WEIGHTS",
    "ELoFTR",
    "ELoFTRMatcher",
    "OrientationField",
    "build_model",
    "coarse_confidence",
    "fine_windows",
]
