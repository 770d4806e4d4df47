"""The bundle manifest: what a model bundle holds, and the checks the registry runs on it.

Torch-free on purpose: the server reads and verifies manifests with this module.
"""

import functools
import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from diffnav.diffusion.edm import EDMSchedule
from diffnav.diffusion.sampler import Churn, Solver

MANIFEST_FILE = "manifest.json"
FORMAT_VERSION = 1
KINDS = ("localizer", "joint")


class BundleError(ValueError):
    """A bundle whose manifest is missing, malformed or does not match its files."""


@dataclass(frozen=True)
class TensorSpec:
    name: str
    shape: tuple  # ints, or axis names ("M", "B") for the dynamic batch axes
    dtype: str  # numpy dtype name: "float32" | "int64"


@dataclass(frozen=True)
class GraphSpec:
    onnx: str  # file name of the ONNX graph inside the bundle
    torchscript: str | None  # file name of the TorchScript module, or None
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]


@dataclass(frozen=True)
class Schedule:
    """EDM noise schedule of the model (Karras et al. 2022)."""

    sigma_min: float
    sigma_max: float
    sigma_data: float
    rho: float

    @functools.cache  # noqa: B019 (frozen and small: one entry per bundle, asked on every replan)
    def edm(self) -> EDMSchedule:
        """The sampler's schedule (P_mean, P_std are training-only and keep their defaults)."""
        return EDMSchedule(**asdict(self))


@dataclass(frozen=True)
class SamplerDefaults:
    localize_steps: int  # denoising steps of a localization from noise
    plan_steps: int  # denoising steps of a plan from noise
    replan_steps: int  # denoising steps of a warm-started replan
    replan_sigma: float  # noise level the previous path is noised to before a replan
    heun: bool  # deterministic runs: second-order (Heun) steps instead of Euler
    lower_order_final: bool = False  # Heun runs: an Euler step on the last interval before sigma = 0
    stop_at_sigma_min: bool = False  # deterministic runs end at sigma_min, without the last denoiser call
    churn: float = 0.0  # EDM's S_churn for stochastic runs of the EDM solver; 0 = none
    churn_sigma_min: float = 0.0  # EDM's S_min: churn only at sigma >= this
    sde_eta: float = 0.0  # > 0: stochastic runs use DPM-Solver++(2M) SDE with this eta instead of churn
    stochastic_min_steps: int = 1  # runs of fewer steps stay deterministic: the fresh noise needs steps to go

    def __post_init__(self):
        if self.sde_eta < 0.0 or self.churn < 0.0 or self.stochastic_min_steps < 1:
            raise ValueError("sampler: sde_eta and churn must be >= 0, stochastic_min_steps >= 1")

    def solver_for(self, steps: int) -> Solver:
        """How a run of `steps` steps samples: DPM-Solver++(2M) SDE, EDM with churn, or EDM's ODE."""
        deterministic = Solver(
            "heun" if self.heun else "euler",
            lower_order_final=self.lower_order_final,
            stop_at_sigma_min=self.stop_at_sigma_min,
        )
        if steps < self.stochastic_min_steps:
            return deterministic
        if self.sde_eta > 0.0:
            return Solver("dpmpp_2m_sde", eta=self.sde_eta)
        if self.churn > 0.0:
            return replace(deterministic, churn=Churn(S_churn=self.churn, S_min=self.churn_sigma_min))
        return deterministic

    @classmethod
    def from_dict(cls, d: dict) -> "SamplerDefaults":
        d = dict(d)
        if "churn_min_steps" in d:  # bundles up to 0.3 named the threshold after churn, their only option
            d["stochastic_min_steps"] = d.pop("churn_min_steps")
        return cls(**d)


@dataclass(frozen=True)
class Manifest:
    name: str
    version: str
    kind: str  # "localizer" | "joint"
    map_size: int  # raster cells per side
    num_rays: int  # scan rays the model takes (full circle)
    horizon: int  # poses per sample: 1 for the localizer, N for the joint model
    schedule: Schedule
    sampler: SamplerDefaults
    graphs: dict[str, GraphSpec]  # "encoder", "denoiser"
    parameters: dict[str, int]  # parameter counts per module
    files: dict[str, str] = field(default_factory=dict)  # file name -> sha256 hex
    default: bool = False  # served when a request names no model
    created: str = ""  # ISO 8601 UTC time of the export
    format: int = FORMAT_VERSION

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Manifest":
        try:
            graphs = {
                key: GraphSpec(
                    onnx=g["onnx"],
                    torchscript=g.get("torchscript"),
                    inputs=tuple(TensorSpec(t["name"], tuple(t["shape"]), t["dtype"]) for t in g["inputs"]),
                    outputs=tuple(TensorSpec(t["name"], tuple(t["shape"]), t["dtype"]) for t in g["outputs"]),
                )
                for key, g in d["graphs"].items()
            }
            m = cls(
                name=str(d["name"]),
                version=str(d["version"]),
                kind=d["kind"],
                map_size=int(d["map_size"]),
                num_rays=int(d["num_rays"]),
                horizon=int(d["horizon"]),
                schedule=Schedule(**d["schedule"]),
                sampler=SamplerDefaults.from_dict(d["sampler"]),
                graphs=graphs,
                parameters={k: int(v) for k, v in d["parameters"].items()},
                files=dict(d.get("files", {})),
                default=bool(d.get("default", False)),
                created=str(d.get("created", "")),
                format=int(d.get("format", FORMAT_VERSION)),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise BundleError(f"malformed manifest: {type(e).__name__}: {e}") from e
        if m.kind not in KINDS:
            raise BundleError(f"unknown model kind {m.kind!r} (expected one of {KINDS})")
        if m.format != FORMAT_VERSION:
            raise BundleError(f"manifest format {m.format} is not supported (expected {FORMAT_VERSION})")
        if set(m.graphs) != {"encoder", "denoiser"}:
            raise BundleError(f"manifest graphs are {sorted(m.graphs)}, expected encoder and denoiser")
        return m


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest(bundle_dir: Path, manifest: Manifest) -> None:
    """Write manifest.json with the sha256 of every other file in the bundle."""
    bundle_dir = Path(bundle_dir)
    paths = [p for p in sorted(bundle_dir.iterdir()) if p.is_file() and p.name != MANIFEST_FILE]
    files = {p.name: sha256_file(p) for p in paths}
    d = manifest.to_dict() | {"files": files}
    (bundle_dir / MANIFEST_FILE).write_text(json.dumps(d, indent=2) + "\n")


def read_manifest(bundle_dir: Path) -> Manifest:
    path = Path(bundle_dir) / MANIFEST_FILE
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise BundleError(f"no {MANIFEST_FILE}") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BundleError(f"unreadable {MANIFEST_FILE}: {e}") from e
    if not isinstance(d, dict):
        raise BundleError(f"{MANIFEST_FILE} is not a JSON object")
    return Manifest.from_dict(d)


def verify_bundle(bundle_dir: Path) -> Manifest:
    """Read the manifest and check that every graph file is listed and every listed file matches."""
    bundle_dir = Path(bundle_dir)
    m = read_manifest(bundle_dir)
    for key, g in m.graphs.items():
        for fname in (g.onnx, g.torchscript):
            if fname is not None and fname not in m.files:
                raise BundleError(f"{key} file {fname} has no checksum in the manifest")
    for fname, digest in m.files.items():
        path = bundle_dir / fname
        if Path(fname).name != fname or not path.is_file():
            raise BundleError(f"missing file {fname}")
        if sha256_file(path) != digest:
            raise BundleError(f"checksum mismatch for {fname}")
    return m
