"""Detection into a results file: read a COCO file, open a backend, detect, validate and write COCO results.

`detect_to_file` is what `pointglip detect` does, callable from Python; it returns a `DetectSummary` (the CLI prints
it as a table or as JSON).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pointglip_data.errors import OutputError, UsageError


@dataclass(frozen=True)
class DetectSummary:
    """What a detection run wrote: `names` (the prompt's classes), their `category_ids`, detections per class."""

    out: Path
    backend: str
    images: int
    detections: int
    names: tuple[str, ...]
    category_ids: tuple[int, ...]
    per_class: dict[str, int]
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "out": str(self.out),
            "backend": self.backend,
            "images": self.images,
            "detections": self.detections,
            "per_class": dict(self.per_class),
            "seconds": round(self.seconds, 2),
        }


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Torch's intra-op threads inside the block (0: all cores the process may use); the process-wide count is
    restored after it."""
    from pointglip_data.cores import machine_cores
    from pointglip_data.errors import require

    if threads < 0:
        raise UsageError(f"threads must be 0 (all cores) or more, got {threads}")
    torch = require("torch", "detector")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads or machine_cores())
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def detect_to_file(
    images: str | Path,
    out: str | Path,
    *,
    backend: str = "builtin",
    checkpoint: str | Path | None = None,
    weights: str | Path | None = None,
    prompt: str | None = None,
    image_root: str | Path | None = None,
    image_field: str = "file_name",
    settings: Any = None,
    device: str | None = None,
    threads: int = 0,
    seed: int = 0,
    size_prior: str | Path | None = None,
    with_names: bool = False,
    overwrite: bool = False,
    on_start: Callable[[int], None] | None = None,
    on_batch: Callable[[int], None] | None = None,
) -> DetectSummary:
    """Detect the prompt's classes (default: the backend's or the COCO file's) on the images of COCO file `images`
    and write the results to `out` (validated against the `detections` schema, written atomically).

    `settings` is a `detector.infer.DetectSettings` (default thresholds when None); `on_start(number_of_images)`
    and `on_batch(images_done)` report progress.
    """
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import DetectSettings, checked_names, open_backend, resolve_categories
    from pointglip_data.detector.infer import detect as run_detect
    from pointglip_data.detector.prompt import parse_prompt
    from pointglip_data.evaluate.provenance import write_provenance
    from pointglip_data.io.jsonio import write_json
    from pointglip_data.io.schema import validate

    settings = (settings or DetectSettings()).validate()
    if threads < 0:
        raise UsageError(f"--threads must be 0 (all cores) or more, got {threads}")
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"{out}: is a folder; --out names the results file")
    if out.exists() and not overwrite:
        raise OutputError(f"{out}: exists (pass --overwrite to replace it)")
    names = parse_prompt(prompt) if prompt is not None else None
    coco = load_coco(images, image_root, image_field=image_field)
    model = open_backend(
        backend,
        checkpoint=str(checkpoint) if checkpoint else None,
        weights=str(weights) if weights else None,
        device=device,
        seed=seed,
        train_json=str(size_prior) if size_prior else None,
    )
    if names is None:
        names = list(getattr(model, "class_names", None) or coco.categories.values())
    names = checked_names(model, names)
    category_ids = resolve_categories(names, coco.categories)
    absent = any(cid not in coco.categories for cid in category_ids)
    t0 = time.perf_counter()
    if on_start is not None:
        on_start(len(coco.images))
    with torch_threads(threads):
        results = run_detect(
            model, coco.images, names, category_ids, settings, on_batch=on_batch, with_names=with_names or absent
        )
    # A results list that breaks its own schema is a bug: fail before writing anything.
    validate(results, "detections")
    write_json(out, results, indent=False)
    # What produced the results goes beside them (the results stay a plain pycocotools list); evaluate reads it.
    write_provenance(
        out,
        backend=backend,
        classes=list(zip(names, category_ids)),
        num_detections=len(results),
        images=images,
        num_images=len(coco.images),
        checkpoint=checkpoint,
        weights=weights,
        prompt=prompt,
        settings={**dataclasses.asdict(settings), "image_field": image_field, "seed": seed},
    )
    counts = {n: 0 for n in names}
    index = {cid: n for n, cid in zip(names, category_ids)}
    for r in results:
        counts[index[r["category_id"]]] += 1
    return DetectSummary(
        out=out,
        backend=backend,
        images=len(coco.images),
        detections=len(results),
        names=tuple(names),
        category_ids=tuple(category_ids),
        per_class=counts,
        seconds=time.perf_counter() - t0,
    )
