"""Model registry: loads verified bundles from a models directory and serves them by name.

Several names and versions live side by side (`name` = its newest version, `name@version`
exact). A bundle whose manifest or checksums do not match is refused with a log line and
does not stop the others. Bundles can be added while serving; every method is thread-safe.
"""

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path

from diffnav_export.manifest import MANIFEST_FILE, BundleError, Manifest, verify_bundle
from diffnav_server.engine.backends import load_graph
from diffnav_server.engine.errors import NotFoundError
from diffnav_server.engine.types import ModelInfo

log = logging.getLogger(__name__)


def default_models_dir() -> Path:
    """The repository's bundled models/ (next to server/)."""
    return Path(__file__).resolve().parent.parent / "models"


def _version_key(version: str) -> tuple:
    # "1.10" sorts after "1.9": compare numeric runs as numbers.
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", version))


@dataclass
class LoadedModel:
    """A verified bundle with its encoder and denoiser graphs open."""

    manifest: Manifest
    path: Path
    encoder: object  # backends.OrtGraph | backends.TorchScriptGraph
    denoiser: object

    @property
    def ref(self) -> str:
        return self.manifest.ref

    @property
    def kind(self) -> str:
        return self.manifest.kind

    def newness(self) -> tuple:
        return (self.manifest.created, _version_key(self.manifest.version))


class Registry:
    def __init__(self, models_dir: Path | None = None, backend: str = "onnx", threads: int | None = None):
        self.models_dir = Path(models_dir) if models_dir is not None else default_models_dir()
        self.backend = backend
        self.threads = threads
        self.refused: dict[str, str] = {}  # bundle path -> reason
        self._models: dict[str, LoadedModel] = {}  # "name@version" -> model
        self._lock = threading.RLock()

    def rescan(self) -> list[str]:
        """Load every bundle under models_dir not loaded yet; return the refs loaded now."""
        if not self.models_dir.is_dir():
            log.warning("models directory %s does not exist", self.models_dir)
            return []
        with self._lock:
            known = {m.path for m in self._models.values()}
        loaded = []
        for manifest_path in sorted(self.models_dir.glob(f"*/{MANIFEST_FILE}")):
            bundle = manifest_path.parent.resolve()
            if bundle in known:
                continue
            try:
                loaded.append(self.load(bundle).ref)
            except (BundleError, OSError, RuntimeError) as e:
                self.refused[str(bundle)] = str(e)
                log.error("refused model bundle %s: %s", bundle, e)
        return loaded

    def load(self, path: Path) -> LoadedModel:
        """Verify one bundle and open its graphs; it replaces a loaded bundle of the same ref."""
        path = Path(path).resolve()
        manifest = verify_bundle(path)
        graphs = {}
        for key, spec in manifest.graphs.items():
            try:
                graphs[key] = load_graph(self.backend, path, spec, threads=self.threads)
            except Exception as e:  # onnxruntime's errors derive from Exception only
                raise BundleError(f"cannot open the {key} graph: {type(e).__name__}: {e}") from e
            declared_in = {t.name for t in spec.inputs}
            declared_out = [t.name for t in spec.outputs]
            if not set(graphs[key].input_names) <= declared_in or graphs[key].output_names != declared_out:
                raise BundleError(f"the {key} graph's inputs/outputs do not match the manifest")
        model = LoadedModel(manifest, path, graphs["encoder"], graphs["denoiser"])
        with self._lock:
            self._models[model.ref] = model
        self.refused.pop(str(path), None)
        log.info("loaded model %s (%s) from %s", model.ref, model.kind, path)
        return model

    def default(self, kind: str | None = None) -> LoadedModel | None:
        """The default model of `kind`: its newest flagged bundle, else its newest bundle.

        Without `kind`, the server's default: the same rule among the joint models (the ones
        that can plan), or among all models when no joint model is loaded. So a flag on a
        localizer picks the default localizer and never displaces the joint model.
        """
        with self._lock:
            models = [m for m in self._models.values() if kind is None or m.kind == kind]
        if kind is None:
            models = [m for m in models if m.kind == "joint"] or models
        if not models:
            return None
        flagged = [m for m in models if m.manifest.default]
        return max(flagged or models, key=LoadedModel.newness)

    def get(self, ref: str | None = None, kind: str | None = None) -> LoadedModel:
        """`None` = the default (of `kind` if given and loaded), `name` = newest version, `name@version`."""
        if ref is None:
            model = (kind and self.default(kind)) or self.default()
            if model is None:
                raise NotFoundError("no model is loaded")
            return model
        with self._lock:
            if "@" in ref:
                model = self._models.get(ref)
            else:
                named = [m for m in self._models.values() if m.manifest.name == ref]
                model = max(named, key=LoadedModel.newness) if named else None
        if model is None:
            raise NotFoundError(f"unknown model {ref!r}")
        return model

    def models(self) -> list[ModelInfo]:
        default = self.default()
        return [
            ModelInfo(
                name=m.manifest.name,
                version=m.manifest.version,
                kind=m.kind,
                map_size=m.manifest.map_size,
                num_rays=m.manifest.num_rays,
                horizon=m.manifest.horizon,
                default=m is default,
            )
            for m in self.all()
        ]

    def all(self) -> list[LoadedModel]:
        with self._lock:
            return sorted(self._models.values(), key=lambda m: m.ref)

    def __len__(self) -> int:
        with self._lock:
            return len(self._models)
