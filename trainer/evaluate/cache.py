"""An on-disk cache of the models trained for evaluation folds, shared between experiments.

Several experiments train the same learner on the same fold (``subjects``, ``noise``, ``beyond``,
``timeline`` and ``poses`` all use the configuration-D leave-one-subject-out models). With
``--cache DIR`` the first experiment saves each trained model as ``DIR/<key>.spz`` and the later ones
load it instead of training again.

The key is a sha256 over everything the trained model depends on: the fold's training data (every
orientation, the subjects' offsets, the frame rate and the trial ranges), the learner kind, the
sensor configuration, every :class:`LearnSettings` field, and the source code of the training: every
module of ``sparsepose.trainer`` (outside ``evaluate``) and ``sparsepose.core`` that ``models/train.py``
imports, followed transitively (top-level imports and those inside functions), plus the model container
(``core/model.py``) and file format (``core/modelfile.py``). So a changed trainer never returns a
stale model, while a file nothing imports (someone's work in progress) or a change in prediction
code only (the NNS search: the file holds the parameters, prediction runs the current code) does
not invalidate the cache. The MLP's key leaves out the NNS prototype pruning (and the NNS code it
imports), which MLP training never runs. Timings (the ``cost`` experiment) are never taken from the
cache.
"""

from __future__ import annotations

import ast
import hashlib
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sparsepose.core.body import SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

if TYPE_CHECKING:  # annotations only: learners imports the training code, which the cache does not need
    from .learners import LearnSettings

#: Where the packages whose code a trained model depends on live (the trainer and the shared core).
_PACKAGES = {
    "sparsepose.trainer": Path(__file__).resolve().parents[1],
    "sparsepose.core": Path(__file__).resolve().parents[2] / "sparsepose" / "core",
}

#: The module that trains; its imports are followed (see :func:`learner_sources`).
ROOTS = ("sparsepose.trainer.models.train",)
#: Hashed, but their imports are not followed: the model container and its file format. A cached file
#: holds the trained *parameters*; prediction always runs the current code (e.g. ``core/nns.py``'s
#: search), so a change in prediction code alone does not make a cached model stale.
NO_FOLLOW = ("sparsepose.core.model", "sparsepose.core.modelfile")
#: Per learner: modules its training never runs (the MLP never prunes an NNS database).
NOT_USED_BY = {"mlp": ("sparsepose.trainer.models.prototypes",)}
#: Never followed: the evaluation itself.
_EXCLUDED = "sparsepose.trainer.evaluate"


def _module_file(dotted: str) -> Path | None:
    """An absolute module name in one of :data:`_PACKAGES` -> its file (module or package ``__init__``)."""
    for pkg, root in _PACKAGES.items():
        if dotted == pkg or dotted.startswith(pkg + "."):
            rest = dotted[len(pkg) :].lstrip(".")
            base = root.joinpath(*rest.split(".")) if rest else root
            for cand in (base.with_suffix(".py"), base / "__init__.py"):
                if cand.is_file():
                    return cand
    return None


def _module_name(path: Path) -> str:
    for pkg, root in _PACKAGES.items():
        if path.is_relative_to(root):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts and parts[-1] == "__init__":
                parts.pop()
            return ".".join([pkg, *parts])
    raise ValueError(path)


def _imports(path: Path) -> set[str]:
    """Modules of :data:`_PACKAGES` imported anywhere in ``path`` (top level or inside functions)."""
    own = _module_name(path)
    pkg = own if path.name == "__init__.py" else own.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            elif node.module:
                mod = node.module
            else:
                continue
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        found.update(n for n in names if _module_file(n) is not None)
    return found


def learner_sources(kind: str = "nns") -> list[str]:
    """The training module and every trainer/core module it imports, transitively (``evaluate``
    excluded; :data:`NO_FOLLOW` modules are included but their imports are not followed)."""
    todo = [*ROOTS, *NO_FOLLOW]
    skip = set(NOT_USED_BY.get(kind, ()))
    seen: set[str] = set(skip)
    while todo:
        m = todo.pop()
        if m in seen or m == _EXCLUDED or m.startswith(_EXCLUDED + "."):
            continue
        seen.add(m)
        f = _module_file(m)
        if f is not None and m not in NO_FOLLOW:
            todo.extend(_imports(f) - seen)
    return sorted(seen - skip)


def source_hash(kind: str = "nns") -> str:
    """sha256 over the source of :func:`learner_sources` (a file nothing imports does not count)."""
    h = hashlib.sha256()
    for m in learner_sources(kind):
        f = _module_file(m)
        assert f is not None
        h.update(m.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def data_hash(ds: Dataset) -> str:
    h = hashlib.sha256()
    for arr in (ds.quat, ds.offsets, ds.ends):
        a = np.ascontiguousarray(arr)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(repr(float(ds.frame_rate)).encode())
    h.update(repr(list(ds.subjects)).encode())
    h.update(repr([(t.subject, t.start, t.stop, t.activity) for t in ds.trials]).encode())
    return h.hexdigest()


def model_key(train_ds: Dataset, kind: str, config: SensorConfiguration, learn: LearnSettings, sources: str) -> str:
    h = hashlib.sha256()
    for part in (data_hash(train_ds), kind, repr(tuple(config.segments)), repr(sorted(asdict(learn).items())),
                 sources):  # fmt: skip
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


class ModelCache:
    """``load``/``store`` trained models by key in one folder."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise SparseposeError(f"model cache {self.folder} exists and is not a folder; choose another --cache")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.sources = {kind: source_hash(kind) for kind in ("mlp", "nns")}

    def key(self, train_ds: Dataset, kind: str, config: SensorConfiguration, learn: LearnSettings) -> str:
        return model_key(train_ds, kind, config, learn, self.sources.get(kind) or source_hash(kind))

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.spz"

    def load(self, key: str):  # noqa: ANN201 -> PoseModel | None
        from sparsepose.core.modelfile import load_model

        p = self.path(key)
        if not p.is_file():
            return None
        try:
            return load_model(p)
        except SparseposeError:
            return None  # unreadable (e.g. another model-file version): train again and replace it

    def store(self, key: str, model: object) -> None:
        from sparsepose.core.modelfile import save_model

        p = self.path(key)
        try:
            save_model(model, p, overwrite=True)  # type: ignore[arg-type]
        except SparseposeError:
            if not p.is_file():  # a concurrent experiment may have written it first; anything else is real
                raise
