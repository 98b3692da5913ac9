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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import data, models
from .checkpoint import load_checkpoint, save_checkpoint
from .contract import ContractModel
from .evaluate import run_protocol, torch_predictor
from .models.plan import PAST_DROP, PLAN_DROP, PLAN_DROP_SCENE, drop_plans, selection_score


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help=f"one of {', '.join(models.names())}")
    p.add_argument("--data", default="dut",
                   help="dut, eth-ucy/<split>, or dut+eth-ucy (DUT with all ETH/UCY pedestrians added to training)")
    p.add_argument("--select-on", choices=["val", "select"], default="val",
                   help="the part that chooses the best epoch: `val` (train on train; how the files shipped before "
                        "issue 11 were made) or, for DUT, `select` (train on `fit`, choose on `select`, and leave "
                        "val untouched)")
    p.add_argument("--fold", type=int, help="for DUT: train on the other training clips (`foldK-rest`) and measure "
                                            "each epoch on fold K (data.DUT_FOLDS; overrides --select-on)")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--batch-peds", type=int, default=1024, help="about this many real pedestrians per batch")
    p.add_argument("--no-augment", action="store_true", help="no random rotations and reflections")
    p.add_argument("--init", type=Path, help="start from this checkpoint's weights (e.g. ETH/UCY pre-training)")
    p.add_argument("--init-twin", type=Path,
                   help="a plan-aware model: start its backbone from this plan-blind twin's checkpoint (its plan "
                        "stream starts at zero, so the model starts as the twin)")
    p.add_argument("--resume", action="store_true", help="continue from --out/last.pt")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--stop-after", type=int, default=0, help="stop after this many epochs (resume later)")
    p.add_argument("--max-windows", type=int, default=0, help="use only the first N windows (smoke tests)")
    return p.parse_args(argv)


@dataclass
class Run:
    """What a training run carries from epoch to epoch (and, through `last.pt`, across a resume)."""

    model: ContractModel
    device: torch.device
    gen_params: list[torch.nn.Parameter]
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    # a GAN's discriminator trains beside the generator with its own optimizer and is never exported
    discriminator: torch.nn.Module | None = None
    d_opt: torch.optim.Optimizer | None = None
    start_epoch: int = 0
    history: list[dict] = field(default_factory=list)
    best: float = float("inf")
    elapsed: float = 0.0

    @property
    def parameters(self) -> int:
        return sum(p.numel() for p in self.gen_params)


def load_windows(args: argparse.Namespace) -> tuple[list[data.Window], list[data.Window]]:
    """The training windows of --data and the windows that choose the best epoch (the first --max-windows of each,
    for smoke tests): train and val, or with `--select-on select` DUT fit and select."""
    train_part, val_part = parts(args)
    train_w = data.load(args.data, train_part, args.root)
    val_w = data.load(args.data, val_part, args.root)
    if args.max_windows:
        train_w, val_w = train_w[: args.max_windows], val_w[: args.max_windows]
    print(f"{train_part}: {data.describe(train_w)}\n{val_part}: {data.describe(val_w)}", flush=True)
    return train_w, val_w


def parts(args: argparse.Namespace) -> tuple[str, str]:
    """(the part trained on, the part that chooses the best epoch)."""
    if getattr(args, "fold", None) is not None:
        if args.data not in ("dut", "dut+eth-ucy"):
            raise ValueError("--fold is defined for --data dut and dut+eth-ucy only")
        return f"fold{args.fold}-rest", f"fold{args.fold}"
    if args.select_on == "val":
        return "train", "val"
    if args.data not in ("dut", "dut+eth-ucy"):
        raise ValueError("--select-on select is defined for --data dut and dut+eth-ucy only")
    return "fit", "select"


def new_run(args: argparse.Namespace, device: torch.device) -> Run:
    """The model (initialised from --seed, or from --init), its optimizers and the learning-rate schedule."""
    torch.manual_seed(args.seed)
    model = models.build(args.model)
    if args.init:
        model.load_state_dict(load_checkpoint(args.init)[0].state_dict())
    if getattr(args, "init_twin", None):
        stranger = f"--init-twin {args.init_twin} is not {args.model}'s plan-blind twin"
        try:
            missing, unexpected = model.load_state_dict(load_checkpoint(args.init_twin)[0].state_dict(), strict=False)
        except RuntimeError as e:  # a parameter of another shape
            raise ValueError(f"{stranger}: {e}") from e
        if unexpected or not getattr(model, "uses_plans", False) or any(not k.startswith("plan_") for k in missing):
            raise ValueError(f"{stranger}: it lacks {[k for k in missing if not k.startswith('plan_')]}, and has "
                             f"{unexpected} besides")
    model.to(device)
    discriminator = getattr(model, "discriminator", None)
    gen_params = model.generator_parameters() if discriminator is not None else list(model.parameters())
    opt = torch.optim.AdamW(gen_params, lr=args.lr, weight_decay=args.weight_decay)
    d_opt = torch.optim.AdamW(discriminator.parameters(), lr=args.lr) if discriminator is not None else None
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.epochs, eta_min=args.lr * 0.02)
    return Run(model, device, gen_params, opt, sched, discriminator, d_opt)


def resume(run: Run, last: Path) -> None:
    """Continue `run` from the state saved in `last` (weights, optimizers, schedule, history)."""
    _, ckpt = load_checkpoint(last)
    run.model.load_state_dict(ckpt["model"])
    run.opt.load_state_dict(ckpt["optimizer"])
    run.sched.load_state_dict(ckpt["scheduler"])
    if run.d_opt is not None:
        run.d_opt.load_state_dict(ckpt["d_optimizer"])
    run.start_epoch, run.history, run.best, run.elapsed = (ckpt["epoch"] + 1, ckpt["history"], ckpt["best"],
                                                           ckpt["elapsed"])
    print(f"resumed from {last} at epoch {run.start_epoch}", flush=True)


def train_epoch(run: Run, windows: list[data.Window], args: argparse.Namespace, epoch: int) -> list[float]:
    """One pass over the training windows; shuffling, augmentation and dropout draw from (seed, epoch).
    Returns the per-batch generator losses."""
    torch.manual_seed(args.seed * 100_003 + epoch)
    rng = np.random.default_rng([args.seed, epoch])
    aug = torch.Generator().manual_seed(args.seed * 100_003 + epoch)
    plans = torch.Generator().manual_seed((args.seed * 100_003 + epoch) * 7 + 43)  # plan dropping, its own stream
    model = run.model
    model.train()
    losses = []
    groups = list(data.batches(windows, args.batch_peds, shuffle=True, rng=rng))
    for i, group in enumerate(groups):
        batch = data.collate(group)
        if not args.no_augment:
            batch = data.augment(batch, aug)
        batch = batch.to(run.device)
        if model.uses_plans:  # the true futures as plans, dropped at random (models/plan.py, drop_plans)
            veh_obs, veh_mask, plan, plan_mask = drop_plans(batch.veh_obs.cpu(), batch.veh_mask.cpu(),
                                                            batch.veh_fut.cpu(), batch.veh_fut_mask.cpu(), plans,
                                                            PLAN_DROP, PLAN_DROP_SCENE, PAST_DROP)
            loss = model.loss(batch.ped_obs, batch.ped_mask, veh_obs.to(run.device), veh_mask.to(run.device),
                              batch.ped_fut, plan.to(run.device), plan_mask.to(run.device))
        else:
            loss = model.loss(batch.ped_obs, batch.ped_mask, batch.veh_obs, batch.veh_mask, batch.ped_fut)
        run.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(run.gen_params, 1.0)
        run.opt.step()
        if run.d_opt is not None:
            d_loss = model.discriminator_loss(batch.ped_obs, batch.ped_mask, batch.ped_fut)
            run.d_opt.zero_grad()
            d_loss.backward()
            run.d_opt.step()
        losses.append(loss.item())
        if (i + 1) % 50 == 0:
            print(f"  epoch {epoch} batch {i + 1}/{len(groups)} loss {np.mean(losses[-50:]):.4f}", flush=True)
    run.sched.step()
    return losses


def end_epoch(run: Run, val_w: list[data.Window], out: Path, epoch: int, losses: list[float], t0: float) -> None:
    """Best-of-20 validation, the history entry, `best.pt` when the validation ADE improved, and `last.pt`."""
    model = run.model
    model.cpu()
    val = run_protocol(torch_predictor(model), val_w, model.noise_dim, seed=0,
                       scene_noise_dim=model.scene_noise_dim)
    entry = {"epoch": epoch, "loss": float(np.mean(losses)), "val_ade": val["ade"], "val_fde": val["fde"]}
    score, shown = val["ade"], ""
    if model.uses_plans:  # chosen on the mean ADE without plans and with the true ones (selection_score)
        with_plans = run_protocol(torch_predictor(model), val_w, model.noise_dim, seed=0,
                                  scene_noise_dim=model.scene_noise_dim, plans="true")
        entry |= {"val_ade_plans": with_plans["ade"], "val_fde_plans": with_plans["fde"]}
        score = selection_score(val["ade"], with_plans["ade"])
        entry["val_score"] = score
        shown = f"  with plans ADE {with_plans['ade']:.4f} FDE {with_plans['fde']:.4f}"
    model.to(run.device)
    run.elapsed += time.perf_counter() - t0
    run.history.append(entry | {"seconds": round(time.perf_counter() - t0, 2)})
    improved = score < run.best
    if improved:
        run.best = score
        save_checkpoint(out / "best.pt", model.cpu(), epoch=epoch, val=val)
        model.to(run.device)
    print(f"epoch {epoch:3d}  loss {np.mean(losses):8.4f}  val ADE {val['ade']:.4f} FDE {val['fde']:.4f}{shown}"
          f"{'  *' if improved else ''}  ({time.perf_counter() - t0:.1f}s, {run.elapsed / 60:.1f} min total)",
          flush=True)
    save_checkpoint(out / "last.pt", model.cpu(), optimizer=run.opt.state_dict(), scheduler=run.sched.state_dict(),
                    d_optimizer=run.d_opt.state_dict() if run.d_opt is not None else None, epoch=epoch,
                    history=run.history, best=run.best, elapsed=run.elapsed)
    model.to(run.device)


def write_record(run: Run, args: argparse.Namespace, argv: list[str] | None) -> None:
    """`run.json`: the command, the history so far, the best epoch and the wall time."""
    train_part, val_part = parts(args)
    record = {"model": args.model, "data": args.data, "train_part": train_part, "select_part": val_part,
              "parameters": run.parameters, "epochs": args.epochs,
              "best_epoch": min(run.history, key=lambda h: h.get("val_score", h["val_ade"]))["epoch"],
              "best_val_ade": run.best,
              "wall_minutes": round(run.elapsed / 60, 2), "seed": args.seed,
              "command": "python -m pedcast_train.train " + shlex.join(argv if argv is not None else sys.argv[1:]),
              "history": run.history}
    (args.out / "run.json").write_text(json.dumps(record, indent=1))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.use_deterministic_algorithms(True)
    args.out.mkdir(parents=True, exist_ok=True)
    device = torch.device(args.device)
    train_w, val_w = load_windows(args)
    run = new_run(args, device)
    last = args.out / "last.pt"
    if args.resume and last.exists():
        resume(run, last)
    print(f"{args.model}: {run.parameters} parameters, epochs {run.start_epoch}..{args.epochs - 1}", flush=True)
    stop = min(args.epochs, run.start_epoch + args.stop_after) if args.stop_after else args.epochs
    for epoch in range(run.start_epoch, stop):
        t0 = time.perf_counter()
        losses = train_epoch(run, train_w, args, epoch)
        end_epoch(run, val_w, args.out, epoch, losses, t0)
        write_record(run, args, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
