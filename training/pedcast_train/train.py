"""Train a model (any family but `linear`, which has nothing to learn).

    python -m pedcast_train.train --model si-pvi-conv --data dut --epochs 40 --out runs/dut/si-pvi-conv

Each epoch ends with a best-of-20 evaluation on the validation part; `last.pt` (to resume with --resume) and
`best.pt` (lowest validation ADE, what gets exported) are written to --out, and `run.json` records the command,
the per-epoch history and the wall time. Training is deterministic for a fixed --seed, also across a resume:
every epoch draws its shuffling, augmentation and dropout from (seed, epoch).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from . import data, models
from .contract import ContractModel
from .evaluate import run_protocol, torch_predictor


def load_checkpoint(path: Path) -> tuple[ContractModel, dict]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = models.rebuild(ckpt["family"], ckpt["config"])
    model.load_state_dict(ckpt["model"])
    model.eval()
    return model, ckpt


def save_checkpoint(path: Path, model: ContractModel, **extra) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"family": type(model).__name__, "config": model.config(), "model": model.state_dict(), **extra}, tmp)
    tmp.replace(path)  # atomic: a run killed mid-write keeps the previous checkpoint


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help=f"one of {', '.join(models.names())}")
    p.add_argument("--data", default="dut", help="dut or eth-ucy/<split>")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--batch-peds", type=int, default=1024, help="about this many real pedestrians per batch")
    p.add_argument("--no-augment", action="store_true", help="no random rotations and reflections")
    p.add_argument("--init", type=Path, help="start from this checkpoint's weights (e.g. ETH/UCY pre-training)")
    p.add_argument("--resume", action="store_true", help="continue from --out/last.pt")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--stop-after", type=int, default=0, help="stop after this many epochs (resume later)")
    p.add_argument("--max-windows", type=int, default=0, help="use only the first N windows (smoke tests)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.use_deterministic_algorithms(True)
    args.out.mkdir(parents=True, exist_ok=True)
    device = torch.device(args.device)

    train_w = data.load(args.data, "train", args.root)
    val_w = data.load(args.data, "val", args.root)
    if args.max_windows:
        train_w, val_w = train_w[: args.max_windows], val_w[: args.max_windows]
    print(f"train: {data.describe(train_w)}\nval:   {data.describe(val_w)}", flush=True)

    torch.manual_seed(args.seed)
    model = models.build(args.model)
    if args.init:
        model.load_state_dict(load_checkpoint(args.init)[0].state_dict())
    model.to(device)
    # a GAN's discriminator trains beside the generator with its own optimizer and is never exported
    discriminator = getattr(model, "discriminator", None)
    gen_params = model.generator_parameters() if discriminator is not None else list(model.parameters())
    opt = torch.optim.AdamW(gen_params, lr=args.lr, weight_decay=args.weight_decay)
    d_opt = torch.optim.AdamW(discriminator.parameters(), lr=args.lr) if discriminator is not None else None
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.epochs, eta_min=args.lr * 0.02)
    start_epoch, history, best, elapsed = 0, [], float("inf"), 0.0
    last = args.out / "last.pt"
    if args.resume and last.exists():
        _, ckpt = load_checkpoint(last)
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        if d_opt is not None:
            d_opt.load_state_dict(ckpt["d_optimizer"])
        start_epoch, history, best, elapsed = ckpt["epoch"] + 1, ckpt["history"], ckpt["best"], ckpt["elapsed"]
        print(f"resumed from {last} at epoch {start_epoch}", flush=True)
    params = sum(p.numel() for p in gen_params)
    print(f"{args.model}: {params} parameters, epochs {start_epoch}..{args.epochs - 1}", flush=True)

    stop = min(args.epochs, start_epoch + args.stop_after) if args.stop_after else args.epochs
    for epoch in range(start_epoch, stop):
        t0 = time.perf_counter()
        torch.manual_seed(args.seed * 100_003 + epoch)
        rng = np.random.default_rng([args.seed, epoch])
        aug = torch.Generator().manual_seed(args.seed * 100_003 + epoch)
        model.train()
        losses = []
        groups = list(data.batches(train_w, args.batch_peds, shuffle=True, rng=rng))
        for i, group in enumerate(groups):
            batch = data.collate(group)
            if not args.no_augment:
                batch = data.augment(batch, aug)
            batch = batch.to(device)
            loss = model.loss(batch.ped_obs, batch.ped_mask, batch.veh_obs, batch.veh_mask, batch.ped_fut)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(gen_params, 1.0)
            opt.step()
            if d_opt is not None:
                d_loss = model.discriminator_loss(batch.ped_obs, batch.ped_mask, batch.ped_fut)
                d_opt.zero_grad()
                d_loss.backward()
                d_opt.step()
            losses.append(loss.item())
            if (i + 1) % 50 == 0:
                print(f"  epoch {epoch} batch {i + 1}/{len(groups)} loss {np.mean(losses[-50:]):.4f}", flush=True)
        sched.step()
        model.cpu()
        val = run_protocol(torch_predictor(model), val_w, model.noise_dim, seed=0)
        model.to(device)
        elapsed += time.perf_counter() - t0
        history.append({"epoch": epoch, "loss": float(np.mean(losses)), "val_ade": val["ade"], "val_fde": val["fde"],
                        "seconds": round(time.perf_counter() - t0, 2)})
        improved = val["ade"] < best
        if improved:
            best = val["ade"]
            save_checkpoint(args.out / "best.pt", model.cpu(), epoch=epoch, val=val)
            model.to(device)
        print(f"epoch {epoch:3d}  loss {np.mean(losses):8.4f}  val ADE {val['ade']:.4f} FDE {val['fde']:.4f}"
              f"{'  *' if improved else ''}  ({time.perf_counter() - t0:.1f}s, {elapsed / 60:.1f} min total)",
              flush=True)
        save_checkpoint(last, model.cpu(), optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                        d_optimizer=d_opt.state_dict() if d_opt is not None else None, epoch=epoch,
                        history=history, best=best, elapsed=elapsed)
        model.to(device)
        record = {"model": args.model, "data": args.data, "parameters": params, "epochs": args.epochs,
                  "best_epoch": min(history, key=lambda h: h["val_ade"])["epoch"], "best_val_ade": best,
                  "wall_minutes": round(elapsed / 60, 2), "seed": args.seed,
                  "command": "python -m pedcast_train.train " + shlex.join(argv if argv is not None else sys.argv[1:]),
                  "history": history}
        (args.out / "run.json").write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
