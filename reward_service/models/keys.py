"""Official MineCLIP checkpoint names ↔ this package's parameter names.

The official ``MineCLIP.state_dict()`` reaches one vision tower under three names
(``image_encoder``, ``reward_head.clip_model.vision_model``, ``clip_model.vision_model``), the
text tower and ``logit_scale`` under two, and spells the temporal encoder the x-transformers way.
A strict official load needs all 788 names; they hold 334 distinct tensors, which are exactly
this package's parameters. Within an alias group the ``clip_model.*`` spelling is *canonical*:
``load_state_dict`` copies it last (so it wins), and the synthetic-weight procedure seeds every
alias from it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

CHECKPOINT_PREFIX = "model."


@dataclass(frozen=True)
class OfficialNames:
    """The official names of one of our parameters (without the ``model.`` prefix)."""

    canonical: str
    aliases: tuple[str, ...]  # every official name, canonical included, in state_dict order


_TEMPORAL_RULES: tuple[tuple[re.Pattern[str], str], ...] = tuple(
    (re.compile(pattern), replacement)
    for pattern, replacement in (
        (r"^pos_emb\.weight$", "pos_emb.emb.weight"),
        (r"^final_norm\.(\w+)$", r"norm.\1"),
        (r"^blocks\.(\d+)\.attn_norm\.(\w+)$", "attn_layers.layers.{attn}.0.0.{0}"),
        (r"^blocks\.(\d+)\.attn\.(to_\w+)\.weight$", "attn_layers.layers.{attn}.1.{0}.weight"),
        (r"^blocks\.(\d+)\.ff_norm\.(\w+)$", "attn_layers.layers.{ff}.0.0.{0}"),
        (r"^blocks\.(\d+)\.ff\.proj_in\.(\w+)$", "attn_layers.layers.{ff}.1.net.0.proj.{0}"),
        (r"^blocks\.(\d+)\.ff\.proj_out\.(\w+)$", "attn_layers.layers.{ff}.1.net.3.{0}"),
    )
)


def _temporal_name(local: str) -> str:
    """Our temporal parameter name → x-transformers' name under ``attn.model``."""
    for pattern, replacement in _TEMPORAL_RULES:
        match = pattern.match(local)
        if match is None:
            continue
        if "{" not in replacement:
            return pattern.sub(replacement, local)
        block = int(match.group(1))
        return replacement.format(match.group(2), attn=2 * block, ff=2 * block + 1)
    raise KeyError(f"no official name for temporal parameter {local!r}")


def official_names(name: str) -> OfficialNames:
    """Map one of our parameter names (``MineCLIP.named_parameters()``) to its official names."""
    group, _, local = name.partition(".")
    aliases: tuple[str, ...]
    if group == "vision":
        canonical = f"clip_model.vision_model.{local}"
        aliases = (
            f"image_encoder.{local}",
            f"reward_head.clip_model.vision_model.{local}",
            canonical,
        )
    elif group == "text":
        canonical = f"clip_model.text_model.{local}"
        aliases = (f"reward_head.clip_model.text_model.{local}", canonical)
    elif name == "logit_scale":
        canonical = "clip_model.logit_scale"
        aliases = ("reward_head.clip_model.logit_scale", canonical)
    elif group == "temporal":
        canonical = f"temporal_encoder.attn.model.{_temporal_name(local)}"
        aliases = (canonical,)
    elif group == "reward_head":
        canonical = name
        aliases = (canonical,)
    else:
        raise KeyError(f"no official name for parameter {name!r}")
    return OfficialNames(canonical=canonical, aliases=aliases)
