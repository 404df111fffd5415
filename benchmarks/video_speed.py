"""Training and inference clips per second of the default video classifier on this CPU.

    python benchmarks/video_speed.py [--threads 2] [--repeats 5]

Measures the default model (small3d, 16 x 64 x 64 clips, width 16) and, as
a same-process baseline, the sensor-fused I3D-D layout, on random clips:
training = forward + backward + AdamW step on batches of 8; inference =
forward of batches of 8 in eval mode. Reports medians over repeats, and the
ratio of the fused model to the default.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from taskmon_plugins.video.models import ClipClassifier


def clips_per_second(model: ClipClassifier, inputs: dict[str, torch.Tensor], train: bool, repeats: int) -> float:
    batch = next(iter(inputs.values())).shape[0]
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-3)
    target = torch.zeros(batch, 2)
    criterion = torch.nn.BCEWithLogitsLoss()
    rates = []
    for r in range(repeats + 1):
        start = time.perf_counter()
        if train:
            model.train()
            loss = criterion(model(inputs).sum(dim=0), target)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        else:
            model.eval()
            with torch.no_grad():
                model(inputs)
        elapsed = time.perf_counter() - start
        if r:  # the first pass warms up allocators and kernels
            rates.append(batch / elapsed)
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--frames", type=int, default=16)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batch", type=int, default=8)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    b, t, s = args.batch, args.frames, args.size
    inputs = {"rgb": torch.rand(b, 3, t, s, s) * 2 - 1, "flow": torch.rand(b, 2, t, s, s) * 2 - 1,
              "wrench": torch.randn(b, 6, t), "gripper": torch.randn(b, 1, t)}
    results = {}
    for label, heads in (("small3d_rgb", [["rgb"]]),
                         ("small3d_I3D-D", [["rgb", "wrench", "gripper"], ["flow", "wrench", "gripper"]])):
        model = ClipClassifier(heads, 2, {"wrench": 6, "gripper": 1})
        results[label] = {
            "parameters": sum(p.numel() for p in model.parameters()),
            "train_clips_per_s": clips_per_second(model, inputs, True, args.repeats),
            "infer_clips_per_s": clips_per_second(model, inputs, False, args.repeats),
        }
    base = results["small3d_rgb"]
    fused = results["small3d_I3D-D"]
    results["ratio_fused_to_default"] = {
        "train": fused["train_clips_per_s"] / base["train_clips_per_s"],
        "infer": fused["infer_clips_per_s"] / base["infer_clips_per_s"],
    }
    results["input"] = {"frames": t, "size": s, "batch": b, "threads": args.threads}
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
