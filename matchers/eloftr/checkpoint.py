"""The checkpoint layouts of MatchAnything-ELoFTR, renamed to our module names in one function:
the official Lightning checkpoint (``matcher.`` + our names), a plain state dict of our names,
and the transformers release (``zju-community/matchanything_eloftr``, EfficientLoFTR names)."""

from __future__ import annotations

import re

# transformers EfficientLoFTR name -> official name (without ``matcher.``); the layer index
# of the coarse transformer is rewritten separately (``_coarse_layer``).
_TRANSFORMERS_RULES = (
    (r"^efficientloftr\.backbone\.stages\.0\.blocks\.0\.", "backbone.layer0."),
    (r"^efficientloftr\.backbone\.stages\.(\d+)\.blocks\.(\d+)\.", r"backbone.layer\1.\2."),
    (r"\.conv1\.conv\.", ".rbr_dense.conv."),
    (r"\.conv1\.norm\.", ".rbr_dense.bn."),
    (r"\.conv2\.conv\.", ".rbr_1x1.conv."),
    (r"\.conv2\.norm\.", ".rbr_1x1.bn."),
    (r"\.identity\.", ".rbr_identity."),
    (r"\.aggregation\.q_aggregation\.", ".aggregate."),
    (r"\.aggregation\.norm\.", ".norm1."),
    (r"\.attention\.o_proj\.", ".merge."),
    (r"\.attention\.([qkv])_proj\.", r".\1_proj."),
    (r"\.mlp\.fc1\.", ".mlp.0."),
    (r"\.mlp\.fc2\.", ".mlp.2."),
    (r"\.mlp\.layer_norm\.", ".norm2."),
    (r"^refinement_layer\.out_conv\.", "fine_preprocess.layer3_outconv."),
    (r"^refinement_layer\.out_conv_layers\.0\.", "fine_preprocess.layer2_"),  # the 1/4 level
    (r"^refinement_layer\.out_conv_layers\.1\.", "fine_preprocess.layer1_"),  # the 1/2 level
    (r"_out_conv1\.", "_outconv."),
    (r"_out_conv2\.", "_outconv2.0."),
    (r"_batch_norm\.", "_outconv2.1."),
    (r"_out_conv3\.", "_outconv2.3."),
)
_COARSE = re.compile(
    r"^efficientloftr\.local_feature_transformer\.layers\.(\d+)\.(self|cross)_attention"
)


def _coarse_layer(match: re.Match) -> str:
    """transformers' layer N holds a self and a cross block; ours count them in turn."""
    return f"loftr_coarse.layers.{2 * int(match[1]) + (match[2] == 'cross')}"


def is_transformers_key(key: str) -> bool:
    return key.startswith(("efficientloftr.", "refinement_layer."))


def transformers_to_ours(key: str) -> str:
    """A key of transformers' EfficientLoFTR state dict -> our module name. A key no rule
    knows comes back unchanged, so the strict load lists it as unexpected."""
    renamed = _COARSE.sub(_coarse_layer, key)
    for pattern, replacement in _TRANSFORMERS_RULES:
        renamed = re.sub(pattern, replacement, renamed)
    return renamed if renamed != key and not is_transformers_key(renamed) else key


def checkpoint_name(key: str) -> str:
    """Any supported layout's key -> our module name."""
    if is_transformers_key(key):
        return transformers_to_ours(key)
    return key.removeprefix("matcher.")
