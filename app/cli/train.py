"""``matchanything train``: pre-train an ELoFTR with the framework in miniature."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from matchers.devices import DEVICES

from .common import resolved_device


def add_parser(commands) -> None:
    trainer = commands.add_parser(
        "train", help="pre-train an ELoFTR on synthetic, depth-warped and video pairs"
    )
    trainer.add_argument("config", type=Path, help="JSON config (see configs/train/)")
    trainer.add_argument("--out", type=Path, required=True, help="run folder")
    trainer.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    trainer.add_argument("--steps", type=int, help="override optim.steps")
    trainer.add_argument("--threads", type=int, default=1, help="CPU threads for torch")
    trainer.add_argument(
        "--device",
        choices=DEVICES,
        help="override run.device: auto (CUDA, then MPS, then CPU), cpu, cuda, mps",
    )
    trainer.set_defaults(run=run)


def run(args) -> int:
    import torch
    from tqdm import tqdm

    from pretrain.config import load_config
    from pretrain.train import train

    torch.set_num_threads(args.threads)
    overrides: dict = {}
    if args.steps is not None:
        overrides["optim"] = {"steps": args.steps}
    if args.device:
        overrides["run"] = {"device": resolved_device(args)}
    config = load_config(args.config, overrides)
    every = config.run.log_every
    with tqdm(total=config.optim.steps, desc="train", file=sys.stderr, leave=False) as bar:

        def progress(step: int, record: dict) -> None:
            bar.n = step
            bar.set_postfix_str(f"loss {record['loss']:.4f}", refresh=True)
            if step % every == 0 or step == config.optim.steps:
                tqdm.write(
                    f"step {step}: loss {record['loss']:.4f} (coarse {record['coarse']:.4f}, "
                    f"fine {record['fine']:.4f}, subpixel {record['subpixel']:.4f}) "
                    f"lr {record['lr']:.2e} {record['seconds']:.2f} s/step",
                    file=sys.stdout,
                )
            validated = config.run.validate_every and step % config.run.validate_every == 0
            if validated:
                last = (args.out / "validation.jsonl").read_text().splitlines()[-1]
                tqdm.write(f"step {step}: model-selection score {json.loads(last)['score']}")

        last = train(config, args.out, resume=args.resume, progress=progress)
    print(f"done at step {last.get('step', config.optim.steps)}; weights in {args.out}")
    return 0
