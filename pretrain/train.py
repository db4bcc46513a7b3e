"""The training loop: batches from the data engine, ELoFTR's losses, AdamW, checkpoints
that resume exactly (every step's data is drawn from a generator seeded by (seed, step)),
a JSON-lines loss log and PNGs of sample pairs with their ground-truth matches.

Run folder layout:
  config.json         the resolved config
  data_manifest.json  the files behind each data source
  train_log.jsonl     one line per step: step, losses, lr, seconds, sources, stimuli
  checkpoint.pt       model + optimiser + step (tensors and plain values only)
  samples/step_N.png  the first pair of step N with its GT matches
  model.safetensors   the trained weights (unfused RepVGG, ELoFTR key names)
  validation.jsonl    with run.validate_every: per validated step, its model-selection
                      scores (pretrain.selection)
  best.safetensors    the weights of the best-scoring validated step so far
  validated/step_N.safetensors  the weights of each validated step (comparisons at equal
                      steps)
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch

from matchers.eloftr import CONF_METADATA_KEY, OFFICIAL_OFFSET, ELoFTR
from matchers.prepare import to_grey
from matchers.render import confidence_colors, draw_matches
from matchers.weights import load_strict, read_state_dict

from .config import LossConfig, TrainConfig, to_dict
from .data import PairFactory
from .losses import focal_loss, subpixel_l2
from .pair import TrainPair
from .selection import Selection, draw_sets, score, selection_score
from .supervision import coarse_matches, fine_targets, flow_at


def to_grey_tensor(images: list[np.ndarray], device) -> torch.Tensor:
    """(N, 1, H, W) float in [0, 1] from RGB uint8 images."""
    grey = np.stack([to_grey(i) for i in images]).astype(np.float32)
    return torch.from_numpy(grey / 255.0)[:, None].to(device)


def batch_matches(pairs: list[TrainPair], step: int, limit: int, rng) -> torch.Tensor:
    """(K, 3) int64 (pair, i, j): every GT coarse match, plus a flag column 3 marking the
    at most ``limit`` per pair, drawn at random, that also train the fine stage."""
    rows = []
    for index, pair in enumerate(pairs):
        found = coarse_matches(pair.flow0, pair.flow1, step)
        fine = np.zeros(len(found), np.int64)
        fine[rng.permutation(len(found))[:limit]] = 1
        rows.append(np.column_stack([np.full(len(found), index), found, fine]))
    return torch.from_numpy(np.concatenate(rows) if rows else np.zeros((0, 4), np.int64))


def compute_losses(
    model: ELoFTR, pairs: list[TrainPair], conf: LossConfig, limit: int, rng, device
) -> dict[str, torch.Tensor]:
    """The three losses of a batch and their weighted sum ("loss")."""
    step = model.conf["fine_window"]
    image0 = to_grey_tensor([p.image0 for p in pairs], device)
    image1 = to_grey_tensor([p.image1 for p in pairs], device)
    gt = batch_matches(pairs, step, limit, rng).to(device)
    fine = gt[gt[:, 3] == 1]
    out = model.supervised(image0, image1, fine[:, 0], fine[:, 1], fine[:, 2])
    positive = torch.zeros_like(out["conf_matrix"], dtype=torch.bool)
    positive[gt[:, 0], gt[:, 1], gt[:, 2]] = True
    coarse = focal_loss(out["conf_matrix"], positive, conf.alpha, conf.gamma, conf.negative_weight)

    flow0 = torch.from_numpy(np.stack([p.flow0 for p in pairs])).to(device)
    width = image0.shape[3] // step
    targets = fine_targets(flow0, fine[:, 0], fine[:, 1], fine[:, 2], width, step)
    positive_f = torch.zeros_like(out["conf_matrix_f"], dtype=torch.bool)
    m, pixel = torch.nonzero(targets >= 0, as_tuple=True)
    positive_f[m, pixel, targets[m, pixel]] = True
    fine_loss = focal_loss(out["conf_matrix_f"], positive_f, conf.alpha, conf.gamma, 0.0)

    chosen0 = out["stage1_mkpts0"] + OFFICIAL_OFFSET  # pixel index of the chosen pixels
    residual = flow_at(flow0, fine[:, 0], chosen0) - (out["stage1_mkpts1"] + OFFICIAL_OFFSET)
    subpixel = subpixel_l2(out["subpix_offset"], residual.detach())
    total = (
        conf.coarse_weight * coarse + conf.fine_weight * fine_loss + conf.subpixel_weight * subpixel
    )
    return {
        "loss": total,
        "coarse": coarse,
        "fine": fine_loss,
        "subpixel": subpixel,
        "gt_matches": torch.tensor(float(len(gt))),
    }


def learning_rate(config: TrainConfig, step: int) -> float:
    """Linear warm-up from 10% to the peak, then cosine decay to ``min_lr_ratio``."""
    o = config.optim
    if step < o.warmup_steps:
        return o.lr * (0.1 + 0.9 * step / max(o.warmup_steps, 1))
    progress = (step - o.warmup_steps) / max(o.steps - o.warmup_steps, 1)
    return o.lr * (o.min_lr_ratio + (1 - o.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def sample_image(pair: TrainPair, label: str, count: int = 150) -> np.ndarray:
    """The pair side by side with up to ``count`` GT matches on a regular grid (RGB)."""
    points0, points1 = pair.matches(step=8)
    if len(points0) > count:
        keep = np.linspace(0, len(points0) - 1, count).astype(int)
        points0, points1 = points0[keep], points1[keep]
    colors = confidence_colors(np.linspace(0, 1, len(points0)))
    return draw_matches(pair.image0, pair.image1, points0, points1, colors, text=label)


def save_checkpoint(path: Path, model, optimiser, step: int) -> None:
    temporary = path.with_suffix(".tmp")
    torch.save(
        {"model": model.state_dict(), "optimiser": optimiser.state_dict(), "step": step}, temporary
    )
    temporary.replace(path)


def export_weights(model: ELoFTR, path: Path) -> None:
    """Weights as safetensors with the architecture in the metadata (what
    ``matchers.eloftr.build_model`` reads back)."""
    from safetensors.torch import save_file

    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(tensors, str(path), metadata={CONF_METADATA_KEY: json.dumps(model.conf)})


class Validation:
    """The run's model selection: the model scored on ``pretrain.selection``'s sets (drawn
    once per process), a line per validated step in validation.jsonl, each validated step's
    weights kept in validated/ and the best-scoring step's as best.safetensors (a later step
    wins a tie)."""

    def __init__(self, out: Path, selection: Selection):
        self.out, self.selection, self.sets = out, selection, None
        self.log = out / "validation.jsonl"

    def scores(self) -> dict[int, float]:
        """{step: selection score} of the steps validated so far."""
        if not self.log.exists():
            return {}
        records = map(json.loads, self.log.read_text().splitlines())
        return {record["step"]: record["score"] for record in records}

    def __call__(self, model: ELoFTR, step: int) -> None:
        """Score the model at ``step`` unless that step is logged already. The global torch
        RNG is left as it was, so the training stays exactly as it would be without."""
        earlier = self.scores()
        if step in earlier:
            return
        began = time.perf_counter()
        self.sets = self.sets or draw_sets(self.selection)
        snapshot = self.out / "snapshot.safetensors"
        export_weights(model, snapshot)
        with torch.random.fork_rng(devices=[]):
            result = score(snapshot, self.sets, self.selection)
        value = selection_score(result)
        seconds = round(time.perf_counter() - began, 1)
        record = {"step": step, "score": value, "seconds": seconds, "sets": result}
        # The weights first, the log line last: an interruption before the line leaves the
        # step unlogged, so a resumed run redoes it and rewrites both files.
        kept = self.out / "validated" / f"step_{step:06d}.safetensors"
        kept.parent.mkdir(exist_ok=True)
        snapshot.replace(kept)
        if value >= max(earlier.values(), default=-math.inf):
            partial = self.out / "best.tmp"
            shutil.copyfile(kept, partial)
            partial.replace(self.out / "best.safetensors")
        with self.log.open("a") as handle:
            handle.write(json.dumps(record) + "\n")


def train(
    config: TrainConfig,
    out: Path,
    resume: bool = False,
    progress: Callable[[int, dict], None] | None = None,
    selection: Selection | None = None,
) -> dict[str, float]:
    """Train (or resume) into ``out``; returns the last step's losses. ``progress(step,
    record)`` is called after every step. With ``run.validate_every`` the model is scored on
    ``selection`` (default ``Selection()``) at every multiple of it, right after that step's
    checkpoint; a resumed run first scores its checkpoint's step if an interruption lost it."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "samples").mkdir(exist_ok=True)
    device = torch.device(config.run.device)
    torch.manual_seed(config.run.seed)
    model = ELoFTR(config.model).to(device).train()
    optimiser = torch.optim.AdamW(
        model.parameters(), lr=config.optim.lr, weight_decay=config.optim.weight_decay
    )
    checkpoint_path, log_path = out / "checkpoint.pt", out / "train_log.jsonl"
    start = 0
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location=device, weights_only=True)
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        start = int(state["step"])
        _truncate_log(log_path, start)
    else:
        if config.run.init:
            init = Path(config.run.init)
            load_strict(model, read_state_dict(init), lambda key: key, init.name)
        for stale in (log_path, out / "validation.jsonl", out / "best.safetensors"):
            stale.unlink(missing_ok=True)
    factory = PairFactory(config.data, config.stimulus)
    (out / "config.json").write_text(json.dumps(to_dict(config), indent=2))
    (out / "data_manifest.json").write_text(json.dumps(factory.manifest, indent=2))
    every = config.run.validate_every
    validation = Validation(out, selection or Selection()) if every else None
    if validation and start and start % every == 0:
        validation(model, start)
    record: dict = {}
    for step in range(start, config.optim.steps):
        began = time.perf_counter()
        rng = np.random.default_rng([config.run.seed, step])
        drawn = [factory(rng) for _ in range(config.optim.batch_size)]
        pairs = [pair for pair, _ in drawn]
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(config, step)
        losses = compute_losses(
            model, pairs, config.loss, config.optim.max_fine_matches, rng, device
        )
        optimiser.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.optim.clip)
        optimiser.step()
        record = {
            "step": step + 1,
            **{k: round(float(v.detach()), 6) for k, v in losses.items()},
            "lr": learning_rate(config, step),
            "seconds": round(time.perf_counter() - began, 3),
            "sources": [p.source for p in pairs],
            "stimuli": [s for _, s in drawn],
        }
        with log_path.open("a") as log:
            log.write(json.dumps(record) + "\n")
        if step % config.run.sample_every == 0:
            label = f"step {step} {pairs[0].source} / stimulus {drawn[0][1]}"
            picture = sample_image(pairs[0], label)
            cv2.imwrite(str(out / "samples" / f"step_{step:06d}.png"), picture[..., ::-1])
        done = step + 1
        validating = validation is not None and done % every == 0
        if done % config.run.checkpoint_every == 0 or done == config.optim.steps or validating:
            save_checkpoint(checkpoint_path, model, optimiser, done)
        if validating:
            validation(model, done)
        if progress:
            progress(step + 1, record)
    export_weights(model, out / "model.safetensors")
    return record


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines after the checkpoint's step (work lost by an interruption)."""
    if not path.exists():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    kept = [line for line in lines if json.loads(line)["step"] <= step]
    path.write_text("".join(line + "\n" for line in kept))
