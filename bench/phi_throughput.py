"""The φ stage's images/s against the bare encoder forward on the same images.

    .venv/bin/python bench/phi_throughput.py [--device cpu|cuda]

Stage = the encode-view task's body (read PNGs from the dataset's Parquet, decode, resize and
normalise, forward, write φ to Parquet). Bare = only ``network(x)`` on the already
preprocessed batches, same batch size, threads and device. Rounds alternate.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pi2vec_domains.registry import DatasetConfig, collected_domain  # noqa: E402
from pi2vec_core.encoders import EncoderConfig, build_encoder  # noqa: E402
from storage.dataset_writer import write_collected_dataset  # noqa: E402
from storage.datasets import iter_image_batches  # noqa: E402
from tasks.data import dataset_ref  # noqa: E402
from tasks.features import encode_view  # noqa: E402

CASES = (  # (encoder, dataset resolution)
    (dict(name="random", model="resnet18", image_size=96, batch_size=64), 96),
    (dict(name="random", model="resnet50", image_size=224, batch_size=32), 224),
    (dict(name="vit", weights="none", image_size=224, batch_size=32), 224),  # ViT-B/16 shape, random weights
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {args.threads} threads"
    with tempfile.TemporaryDirectory(prefix="pi2vec-phi-") as store:
        datasets = {}
        print(f"{card}\n\n| encoder | images | stage (images/s) | bare forward (images/s) | stage / bare |\n|---|---|---|---|---|")
        for encoder, resolution in CASES:
            if resolution not in datasets:
                config = DatasetConfig(("assembly-v3",), args.episodes, 60, ("corner",), resolution, 0.3, 0)
                datasets[resolution] = dataset_ref(write_collected_dataset(store, config.key, config.to_dict(),
                                                                           collected_domain(config)), ["corner"])
            dataset = datasets[resolution]
            path = dataset.path
            encoder = {**encoder, "num_threads": args.threads, "device": args.device}
            config = EncoderConfig(**encoder)
            model = build_encoder(config)
            batches = [model.preprocess(b) for b in iter_image_batches(path, "corner", config.batch_size)]
            images = sum(len(b) for b in batches)
            stage = bare = 0.0
            torch.set_num_threads(args.threads)
            for _ in range(args.rounds):
                started = time.perf_counter()
                encode_view.fn(store=store, dataset=dataset, encoder=config.to_dict(), view="corner")
                sync()
                stage += time.perf_counter() - started
                started = time.perf_counter()
                with torch.inference_mode():
                    for batch in batches:
                        model.network(batch)
                sync()
                bare += time.perf_counter() - started
            label = f"{config.name}:{config.resolved_model} @ {config.image_size} px"
            print(f"| {label} | {images} | {args.rounds * images / stage:.1f} | {args.rounds * images / bare:.1f} | "
                  f"{bare / stage:.0%} |", flush=True)


if __name__ == "__main__":
    main()
