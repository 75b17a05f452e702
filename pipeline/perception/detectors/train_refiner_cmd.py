"""``doorkit train-refiner``: train the handle-box refiner (refiner.py) on crops around HandleNet's
handle candidates and around jittered true handles, from DoorDetect photos (+ simulator renders).

The stage-1 candidates come from the given HandleNet weights run on each training image once;
every epoch re-draws the jittered truth boxes, flips and colour. Validation runs the whole
two-stage detector (``TorchHandleDetector`` with this refiner) on the validation split and keeps
the weights with the best handle AP50 in ``--out``, one JSON line per epoch in ``<out>.log.jsonl``
and a resumable checkpoint every epoch.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .base import DOORDETECT_CLASSES
from .dataset import colour_jitter, list_ids, load_samples, resolve_data_dir, split_ids, synthetic_samples, \
    training_sim_config
from .metrics import ImageBoxes, evaluate_detections
from .model import load_torch_file, plain_data
from .refiner import (BoxRefiner, HandleRefinerNet, RefinerConfig, candidate_windows, extract_crops,
                      match_candidates, normalise_boxes, refiner_loss, save_refiner, write_refiner_sidecar)
from .torch_detector import DEFAULT_WEIGHTS, TorchHandleDetector, file_sha256

HANDLE = DOORDETECT_CLASSES.index("handle")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default=None, help="DoorDetect-layout folder (default $DOORKIT_DATA or ../shared/data/doordetect)")
    parser.add_argument("--synthetic", type=int, default=0, help="simulator renders (1280x720) mixed into training")
    parser.add_argument("--detector-weights", default=None, help="stage-1 HandleNet weights (default: the shipped ones)")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--lr", type=float, default=2e-3, help="peak AdamW learning rate")
    parser.add_argument("--weight-decay", type=float, default=0.05)
    parser.add_argument("--jitter-per-handle", type=int, default=4, help="jittered truth boxes per handle per epoch")
    parser.add_argument("--positive-iou", type=float, default=0.25,
                        help="a candidate overlapping a true handle this much is trained to move onto it")
    parser.add_argument("--crop-size", type=int, default=RefinerConfig.crop_size, help="crop side [px]")
    parser.add_argument("--context", type=float, default=RefinerConfig.context, help="window side / box longest side")
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="bf16",
                        help="bf16: autocast matmuls/convs to bfloat16 (2x on CPUs with AMX/AVX512-BF16)")
    parser.add_argument("--val-fraction", type=float, default=0.15)
    parser.add_argument("--seed", type=int, default=0, help="split, init and augmentation seed")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--cache-side", type=int, default=1280, help="longest side of cached photos [px]")
    parser.add_argument("--max-images", type=int, default=None, help="use only the first N train and val images (smoke runs)")
    parser.add_argument("--time-budget-min", type=float, default=None, help="wall-clock training budget [min]")
    parser.add_argument("--out", default="pipeline/perception/detectors/weights/handle_refiner.pt",
                        help="best weights file (the shipped refiner's path by default)")
    parser.add_argument("--checkpoint", default=None, help="resumable checkpoint (default checkpoints/<out stem>.ckpt)")
    parser.add_argument("--resume", action="store_true", help="continue from --checkpoint")


def jitter_boxes(boxes: np.ndarray, n: int, rng: np.random.Generator, shift: float = 0.25,
                 log_scale: float = 0.3) -> np.ndarray:
    """n noisy copies of each box (G, 4) -> (G * n, 4): centre moved by N(0, shift) box sizes,
    width and height scaled by exp(N(0, log_scale)) each - candidates like a coarse detector's."""
    boxes = np.repeat(np.asarray(boxes, dtype=np.float64).reshape(-1, 4), n, axis=0)
    wh = boxes[:, 2:] - boxes[:, :2]
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2 + rng.normal(0, shift, (len(boxes), 2)) * wh
    wh = wh * np.exp(rng.normal(0, log_scale, (len(boxes), 2)))
    return np.concatenate([centre - wh / 2, centre + wh / 2], axis=1)


def _training_crops(samples, proposals, config: RefinerConfig, rng: np.random.Generator,
                    jitter_per_handle: int, positive_iou: float):
    """One epoch's crops: (crops (N, S, S, 3) uint8, candidates (N, 4), targets (N, 4), positive (N,))."""
    crops, cands, targets, positives = [], [], [], []
    for sample, stage1 in zip(samples, proposals):
        truth = sample.boxes[sample.class_ids == HANDLE]
        candidates = stage1
        if len(stage1):  # a little noise so the same proposal is not the same crop every epoch
            candidates = jitter_boxes(stage1, 1, rng, shift=0.03, log_scale=0.05)
        if len(truth):
            candidates = np.concatenate([candidates, jitter_boxes(truth, jitter_per_handle, rng)])
        if len(candidates) == 0:
            continue
        wh = candidates[:, 2:] - candidates[:, :2]
        candidates = candidates[(wh >= 1.0).all(axis=1)]
        best, iou = match_candidates(candidates, truth)
        windows = candidate_windows(candidates, config.context, config.min_window_px)
        image = sample.image if rng.random() < 0.5 else colour_jitter(sample.image, rng)
        crops.append(extract_crops(image, windows, config.crop_size))
        cands.append(normalise_boxes(candidates, windows))
        target = np.zeros_like(candidates)
        hit = best >= 0
        target[hit] = truth[best[hit]]
        targets.append(normalise_boxes(target, windows))
        positives.append(iou >= positive_iou)
    crops, cands = np.concatenate(crops), np.concatenate(cands)
    targets, positives = np.concatenate(targets), np.concatenate(positives)
    flip = rng.random(len(crops)) < 0.5  # mirror the crop and both boxes: x -> 1 - x
    crops[flip] = crops[flip, :, ::-1]
    for boxes in (cands, targets):
        boxes[flip] = np.stack([1 - boxes[flip, 2], boxes[flip, 1], 1 - boxes[flip, 0], boxes[flip, 3]], axis=1)
    return crops, cands, targets, positives


def evaluate_two_stage(detector: TorchHandleDetector, samples, dense_cache: list | None = None):
    """DetectionMetrics of the detector (with whatever refiner it holds) on samples; stage-1 dense
    outputs are computed once into ``dense_cache`` and reused."""
    predictions, truths = [], []
    for i, sample in enumerate(samples):
        if dense_cache is not None and i < len(dense_cache):
            dense = dense_cache[i]
        else:
            dense = detector._dense(sample.image)
            if dense_cache is not None:
                dense_cache.append(dense)
        boxes, scores, ids = detector._select(sample.image, *dense, 0.001)
        predictions.append(ImageBoxes(boxes, ids, scores))
        truths.append(ImageBoxes(sample.boxes, sample.class_ids))
    return evaluate_detections(predictions, truths, detector.class_names)


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, args.threads))
    import cv2
    cv2.setNumThreads(1)
    torch.manual_seed(args.seed)
    started = time.time()
    data_dir = resolve_data_dir(args.data)
    train_ids, val_ids = split_ids(list_ids(data_dir), args.val_fraction, args.seed)
    if args.max_images:
        train_ids, val_ids = train_ids[:args.max_images], val_ids[:max(1, args.max_images // 4)]
    out = Path(args.out)
    ckpt_path = Path(args.checkpoint) if args.checkpoint else Path("checkpoints") / f"{out.stem}.ckpt"
    log_path = out.with_suffix(".log.jsonl")
    train = load_samples(data_dir, train_ids, max_side=args.cache_side)
    val = load_samples(data_dir, val_ids, max_side=args.cache_side)
    sim_val: list = []
    if args.synthetic:
        sim = synthetic_samples(args.synthetic, seed=1_000_000 + args.seed, config=training_sim_config(1280))
        n_sim_val = max(1, len(sim) // 10)
        sim_val, sim_train = sim[:n_sim_val], sim[n_sim_val:]
        train = train + sim_train
    detector_weights = Path(args.detector_weights) if args.detector_weights else DEFAULT_WEIGHTS
    stage1 = TorchHandleDetector(detector_weights, refiner=None, num_threads=args.threads)
    config = RefinerConfig(crop_size=args.crop_size, context=args.context)
    proposals = []
    for sample in train:
        boxes, _, ids = stage1.predict(sample.image, score_threshold=config.candidate_threshold)
        proposals.append(boxes[ids == HANDLE][:config.max_candidates])
    print(f"data {data_dir}: train {len(train)} images ({args.synthetic} renders asked), val {len(val)}; "
          f"{sum(map(len, proposals))} stage-1 handle candidates; cached in {time.time() - started:.0f} s",
          file=sys.stderr)

    net = HandleRefinerNet(config)
    optimiser = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    this_command = " ".join(shlex.quote(a) for a in getattr(args, "command_line", ["doorkit", "train-refiner"]))
    start_epoch, best, history, trained_s, invocations = 0, -1.0, [], 0.0, []
    if args.resume:
        if not ckpt_path.exists():
            raise ValueError(f"resume: no checkpoint at {ckpt_path}")
        ckpt = load_torch_file(ckpt_path, "checkpoint")
        net.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimiser"])
        start_epoch, best, history = ckpt["epoch"] + 1, ckpt["best"], ckpt["history"]
        trained_s, invocations = ckpt["trained_s"], ckpt["invocations"]
    invocations = invocations + [{"command": this_command, "from_epoch": start_epoch + 1,
                                  "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}]
    val_dense: list = []
    sim_dense: list = []
    baseline = evaluate_two_stage(stage1, val, val_dense).by_name("handle").ap50
    print(f"stage 1 alone: val handle AP50 {baseline:.4f}", file=sys.stderr)
    budget_s = args.time_budget_min * 60.0 if args.time_budget_min else float("inf")
    autocast = args.precision == "bf16"
    for epoch in range(start_epoch, args.epochs):
        rng = np.random.default_rng([args.seed, epoch])
        epoch_start = time.time()
        crops, cands, targets, positive = _training_crops(train, proposals, config, rng, args.jitter_per_handle,
                                                          args.positive_iou)
        order = rng.permutation(len(crops))
        steps_per_epoch = max(1, len(order) // args.batch)
        sums, steps = {"box": 0.0, "score": 0.0}, 0
        net.train()
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{args.epochs}", file=sys.stderr,
                   mininterval=5.0 if sys.stderr.isatty() else 60.0, dynamic_ncols=True)
        for step in bar:
            progress = max((epoch + step / steps_per_epoch) / args.epochs,
                           (trained_s + time.time() - epoch_start) / budget_s)
            if progress >= 1.0:
                break
            lr = args.lr * min(1.0, (epoch * steps_per_epoch + step + 1) / 200) * \
                (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))
            for group in optimiser.param_groups:
                group["lr"] = lr
            idx = order[step * args.batch:(step + 1) * args.batch]
            x = torch.from_numpy(np.ascontiguousarray(crops[idx].transpose(0, 3, 1, 2))).float().div_(255.0)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
                refined, logit = net(x, torch.from_numpy(cands[idx]).float())
            loss, parts = refiner_loss(refined, logit, torch.from_numpy(targets[idx]).float(),
                                       torch.from_numpy(positive[idx]))
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            for k in sums:
                sums[k] += parts[k]
            steps += 1
            bar.set_postfix(box=f"{sums['box'] / steps:.3f}", score=f"{sums['score'] / steps:.3f}", refresh=False)
        bar.close()
        trained_s += time.time() - epoch_start
        net.eval()
        stage1.refiner = BoxRefiner(net, backend="torch", num_threads=args.threads)
        metrics = evaluate_two_stage(stage1, val, val_dense)
        handle = metrics.by_name("handle")
        record = {"epoch": epoch + 1, "elapsed_s": round(time.time() - started, 1), "steps": steps,
                  "crops": len(crops), "positive_fraction": round(float(positive.mean()), 3),
                  **{k: round(v / max(steps, 1), 4) for k, v in sums.items()},
                  "val_handle_ap50": round(handle.ap50, 4), "val_handle_ap50_95": round(handle.ap50_95, 4),
                  "val_handle_ap50_stage1": round(baseline, 4), "val_map50": round(metrics.map50, 4)}
        if sim_val:
            record["sim_val_handle_ap50"] = round(
                evaluate_two_stage(stage1, sim_val, sim_dense).by_name("handle").ap50, 4)
        stage1.refiner = None
        history.append(record)
        print(json.dumps(record), file=sys.stderr, flush=True)
        with open(log_path, "a") as fh:
            fh.write(json.dumps(record) + "\n")
        if handle.ap50 > best:
            best = handle.ap50
            save_refiner(out, net, {
                "command": this_command, "invocations": invocations, "data": str(data_dir),
                "n_train": len(train_ids), "n_val": len(val_ids), "n_synthetic": args.synthetic,
                "split": {"val_fraction": args.val_fraction, "seed": args.seed},
                "detector_weights": detector_weights.name, "detector_sha256": file_sha256(detector_weights),
                "epoch": epoch + 1, "epochs": args.epochs, "precision": args.precision,
                "val": metrics.to_json(), "val_handle_ap50_stage1": round(baseline, 4), "torch": str(torch.__version__)})
            print(f"saved best (handle AP50 {best:.4f}) to {out}", file=sys.stderr, flush=True)
        ckpt_path.parent.mkdir(parents=True, exist_ok=True)
        # tensors and plain data only: the checkpoint loads back with weights_only=True
        torch.save({"epoch": epoch, "model": net.state_dict(), "optimiser": optimiser.state_dict(),
                    **plain_data({"best": best, "history": history, "trained_s": trained_s,
                                  "invocations": invocations, "config": config.to_dict(),
                                  "args": {k: v for k, v in vars(args).items() if k != "func"}})},
                   ckpt_path)
        if trained_s >= budget_s:
            break
    if out.exists():
        write_refiner_sidecar(out)  # runtime.py then runs it without torch
    print(json.dumps({"best_val_handle_ap50": round(best, 4), "stage1_val_handle_ap50": round(baseline, 4),
                      "epochs_run": len(history), "time_s": round(time.time() - started, 1), "weights": str(out)}))
    return 0
