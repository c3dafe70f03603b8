"""The map configuration: the parameter names of the original BGKOctoMap / semantic BKI codes.

One validated dataclass, loaded from and written to YAML. Every out-of-range value
raises ConfigError naming the field.
"""
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import yaml

from .errors import ConfigError

KERNELS = ("sparse", "counting")
LAYOUTS = ("auto", "pointer", "hashed", "dense")  # kernels/storage.py's LAYOUTS, and "auto"
# The pointer layout was called "sparse" before 2026-12-18, the sparse kernel's name too; files and
# scripts that name it so still work.
FORMER_LAYOUT_NAMES = {"sparse": "pointer"}
STATE_RULES = ("auto", "thresholds", "largest_alpha")
FORGET_UNITS = ("scans", "seconds")

# Default extent at resolution 0.1 m; it scales with the resolution (same voxel count).
DEFAULT_EXTENT_AT_0_1 = {2: (1024.0, 1024.0), 3: (1024.0, 1024.0, 64.0)}


@dataclass
class MapConfig:
    """Parameters of a BKI map.

    Attributes:
        resolution: voxel edge length in metres.
        sf2: σ0, the kernel's signal variance (its value at distance 0).
        ell: ℓ, the kernel's length scale in metres; training points reach voxels within ℓ.
        free_resolution: spacing of free-space samples along each beam (metres).
        free_margin: free samples stop this far short of a hit, in metres (0 = the original recipe).
        free_span: free samples only within this many metres before a beam's end (−1 = the whole beam).
        ds_resolution: voxel size for down-sampling hits and free samples; ≤ 0 turns it off.
        max_range: hits farther than this from the sensor are dropped; −1 = unlimited.
        max_range_free: keep the beams of dropped far hits as free space up to max_range (OctoMap).
        state_rule: how a voxel's state is decided. "thresholds" (BGKOctoMap): OCCUPIED when the
            occupancy probability p = 1 − α₀/Σα exceeds occupied_thresh, FREE when it is below
            free_thresh, each only while the variance is below var_thresh; else UNKNOWN.
            "largest_alpha" (semantic BKI): FREE when the class of largest α is 0 (free space),
            else OCCUPIED; UNKNOWN where nothing was observed or that class's variance is not
            below var_thresh (never, at the default 1). "auto": thresholds for num_class = 2,
            largest_alpha for more classes, as the original codes do.
        free_thresh, occupied_thresh: probability thresholds of the free / occupied states
            (the thresholds rule).
        var_thresh: variance below which a voxel may be classified free or occupied.
        prior_A, prior_B: Beta prior pseudocounts of occupied (α) and free (β).
        priors: optional per-class Dirichlet priors (length num_class; class 0 is free).
        num_class: K, the number of classes including free space (2 = occupancy).
        dim: 2 or 3.
        kernel: "sparse" (BKI) or "counting" (counting sensor model).
        extent: metres per axis the map covers, centred on map_center; None = 1024 × 1024 × 64 m
            at 0.1 m, scaled with the resolution.
        map_center: centre of the extent in metres.
        keep_training: keep the down-sampled training points for continuous queries.
        layout: how the counts are stored (kernels/storage.py): "pointer" (pointer SNodes over leaf
            blocks, CPU and CUDA), for backends without pointer SNodes "hashed" (leaf blocks in a pool
            behind a hash table; unbounded, like pointer) or "dense" (a dense window of `extent`), or
            "auto": pointer on CPU and CUDA, hashed elsewhere. "sparse" is read as "pointer" (its
            former name).
        pool_blocks: leaf blocks the hashed layout allocates at the start (0: 4096); the pool
            doubles when full, except while a view() of the map exists (its kernels hold the fields).
        spatiotemporal: D-BKI's scene-flow model: every scan brings each point's flow (metres per
            scan interval); each voxel keeps a flow magnitude f_k per class, its α_k decay by
            exp(−f_k²) before each scan (see tibki/models/flow.py).
        moving_classes: the dynamic class ids (D-BKI's name); 0 listed means free space is depleted
            too, and the static classes take the moving points' flow so that they are depleted too.
        flow_ell, flow_sf2: length scale (m) and σ0 of the Matérn-3/2 kernel that smooths the speeds
            (D-BKI's code: 0.2 and 0.2, on another scale; tibki's defaults are measured: README).
        flow_reach: the flow kernel reaches voxels within this many metres (−1: ell); beyond it the Matérn
            kernel is cut (its weight at ell 0.3 m is 0.72; reaching 1 m costs 0.009 of static AUC on the street).
        flow_gamma: D-BKI's γ: a voxel's flow becomes γ·v̄ + (1 − γ)·f each scan.
        free_sample: false keeps free space's flow at 0 (D-BKI's flag of that name).
        propagate: add the last scan's moving points again at x + flow (the paper's propagation; D-BKI's
            code never runs it; off by default, as measured on the dynamic demo: README).
        forget_half_life: observed mass decays towards the prior with this half-life (0 = off).
        forget_unit: what forget_half_life counts: "scans", or "seconds" of insert_scan's time=.
        max_mass: clamp each voxel's observed mass Σα to at most this (0 = off), as OctoMap clamps.
    """

    resolution: float = 0.1
    sf2: float = 1.0
    ell: float = 0.3
    free_resolution: float = 0.5
    free_margin: float = 0.1
    free_span: float = -1.0
    ds_resolution: float = 0.1
    max_range: float = -1.0
    max_range_free: bool = False
    state_rule: str = "auto"
    free_thresh: float = 0.3
    occupied_thresh: float = 0.7
    var_thresh: float = 1.0
    prior_A: float = 0.001
    prior_B: float = 0.001
    priors: Optional[list] = None
    num_class: int = 2
    dim: int = 3
    kernel: str = "sparse"
    extent: Optional[list] = None
    map_center: Optional[list] = None
    keep_training: bool = False
    layout: str = "auto"
    pool_blocks: int = 0
    spatiotemporal: bool = False
    moving_classes: Optional[list] = None
    flow_ell: float = 0.5
    flow_sf2: float = 64.0  # chosen on 12 moving worlds, reported on 24 others (benchmarks/study_dynamic.py)
    flow_reach: float = -1.0
    flow_gamma: float = 0.75
    free_sample: bool = True
    propagate: bool = False
    forget_half_life: float = 0.0
    forget_unit: str = "scans"
    max_mass: float = 0.0

    def __post_init__(self) -> None:
        self.layout = FORMER_LAYOUT_NAMES.get(self.layout, self.layout)
        self.validate()

    # --- validation -------------------------------------------------------------
    def validate(self) -> None:
        """Raise ConfigError naming the first field that is out of range."""
        _positive(self, "resolution", "sf2", "ell", "free_resolution")
        for name in ("ds_resolution", "max_range", "var_thresh", "prior_A", "prior_B"):
            _finite(self, name)
        if _finite(self, "free_margin") < 0:
            raise ConfigError(f"config field 'free_margin' must be ≥ 0, got {self.free_margin}")
        for name in ("free_thresh", "occupied_thresh"):
            value = _finite(self, name)
            if not 0.0 < value < 1.0:
                raise ConfigError(f"config field '{name}' must lie in (0, 1), got {value}")
        if self.free_thresh > self.occupied_thresh:
            raise ConfigError(f"config fields 'free_thresh' ({self.free_thresh}) and 'occupied_thresh' "
                              f"({self.occupied_thresh}) are in the wrong order: free_thresh must not exceed it")
        if self.var_thresh <= 0:
            raise ConfigError(f"config field 'var_thresh' must be > 0, got {self.var_thresh}")
        if _finite(self, "free_span") <= 0 and self.free_span != -1:
            raise ConfigError(f"config field 'free_span' must be > 0 or -1 (the whole beam), got {self.free_span}")
        if self.max_range <= 0 and self.max_range != -1:
            raise ConfigError(f"config field 'max_range' must be > 0 or -1 (unlimited), got {self.max_range}")
        for name in ("prior_A", "prior_B"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"config field '{name}' must be > 0, got {getattr(self, name)}")
        if not isinstance(self.num_class, int) or isinstance(self.num_class, bool) or self.num_class < 2:
            raise ConfigError(f"config field 'num_class' must be an integer ≥ 2, got {self.num_class!r}")
        if self.dim not in (2, 3) or isinstance(self.dim, bool):
            raise ConfigError(f"config field 'dim' must be 2 or 3, got {self.dim!r}")
        if self.layout not in LAYOUTS:
            raise ConfigError(f"config field 'layout' must be one of {LAYOUTS}, got {self.layout!r}")
        if not isinstance(self.pool_blocks, int) or isinstance(self.pool_blocks, bool) or self.pool_blocks < 0:
            raise ConfigError(f"config field 'pool_blocks' must be an integer ≥ 0, got {self.pool_blocks!r}")
        if self.state_rule not in STATE_RULES:
            raise ConfigError(f"config field 'state_rule' must be one of {STATE_RULES}, got {self.state_rule!r}")
        if self.kernel not in KERNELS:
            raise ConfigError(f"config field 'kernel' must be one of {KERNELS}, got {self.kernel!r}")
        if self.kernel == "sparse" and self.ell < self.resolution:
            # a training point reaches only voxel centres within ℓ: below one voxel most points reach none
            raise ConfigError(f"config field 'ell' ({self.ell}) is below 'resolution' ({self.resolution}): the kernel "
                              f"would reach no voxel centre from most training points and leave the map nearly "
                              f"empty; use ell ≥ resolution (the original codes use 2–3×) or kernel 'counting'")
        if self.priors is not None:
            if len(self.priors) != self.num_class:
                raise ConfigError(f"config field 'priors' needs num_class = {self.num_class} values, "
                                  f"got {len(self.priors)}")
            for i, p in enumerate(self.priors):
                if not (isinstance(p, (int, float)) and math.isfinite(p) and p > 0):
                    raise ConfigError(f"config field 'priors[{i}]' must be a finite number > 0, got {p!r}")
        for name in ("extent", "map_center"):
            values = getattr(self, name)
            if values is None:
                continue
            if (not hasattr(values, "__len__") or isinstance(values, str) or len(values) != self.dim
                    or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)):
                raise ConfigError(f"config field '{name}' needs {self.dim} finite numbers, got {values!r}")
        if self.extent is not None and min(self.extent) <= 2 * self.ell:
            raise ConfigError(f"config field 'extent' must exceed 2·ell on every axis, got {self.extent}")
        self._validate_dynamics()
        for name in ("max_range_free", "keep_training", "spatiotemporal", "free_sample", "propagate"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"config field '{name}' must be true or false, got {getattr(self, name)!r}")

    def _validate_dynamics(self) -> None:
        """The scene-flow and forgetting fields."""
        _positive(self, "flow_ell", "flow_sf2")
        if _finite(self, "flow_reach") <= 0 and self.flow_reach != -1:
            raise ConfigError(f"config field 'flow_reach' must be > 0 or -1 (= ell), got {self.flow_reach}")
        if not 0.0 < _finite(self, "flow_gamma") <= 1.0:
            raise ConfigError(f"config field 'flow_gamma' must lie in (0, 1], got {self.flow_gamma}")
        for name in ("forget_half_life", "max_mass"):
            if _finite(self, name) < 0:
                raise ConfigError(f"config field '{name}' must be ≥ 0 (0 = off), got {getattr(self, name)}")
        if self.forget_unit not in FORGET_UNITS:
            raise ConfigError(f"config field 'forget_unit' must be one of {FORGET_UNITS}, got {self.forget_unit!r}")
        if self.moving_classes is not None:
            if isinstance(self.moving_classes, (str, bytes)) or not hasattr(self.moving_classes, "__iter__"):
                raise ConfigError(f"config field 'moving_classes' must be a list of class ids, got "
                                  f"{self.moving_classes!r}")
            for c in self.moving_classes:
                if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < self.num_class:
                    raise ConfigError(f"config field 'moving_classes' holds {c!r}: class ids must be integers in "
                                      f"0 … {self.num_class - 1} (num_class = {self.num_class})")
            self.moving_classes = sorted(set(int(c) for c in self.moving_classes))
        if self.keep_training and (self.spatiotemporal or self.forget_half_life > 0 or self.max_mass > 0):
            raise ConfigError("config field 'keep_training' cannot go with a temporal model (spatiotemporal, "
                              "forget_half_life, max_mass): continuous queries sum the kept training points and "
                              "cannot follow the model's decay")
        if self.spatiotemporal and self.kernel != "sparse":
            raise ConfigError("config field 'spatiotemporal' needs kernel 'sparse': the scene-flow model smooths "
                              "flow with kernels (the counting model has none)")

    # --- derived values ---------------------------------------------------------
    @property
    def class_priors(self) -> list:
        """Dirichlet prior of each class: `priors`, else prior_B for free and prior_A shared evenly by
        the K − 1 occupied classes, so that a semantic map's occupancy marginal Beta(Σα_k≥1, α_0) is
        the occupancy map of the same scans (an equal prior_A per class would tilt empty voxels
        towards occupied: p = (K−1)/K at zero mass)."""
        if self.priors is not None:
            return [float(p) for p in self.priors]
        return [float(self.prior_B)] + [float(self.prior_A) / (self.num_class - 1)] * (self.num_class - 1)

    @property
    def flow_reach_m(self) -> float:
        """How far (m) the flow kernel reaches: flow_reach, or ell when it is −1."""
        return float(self.ell if self.flow_reach == -1 else self.flow_reach)

    @property
    def temporal(self) -> bool:
        """Whether the map changes between scans by more than adding mass (flow, forgetting, clamping)."""
        return bool(self.spatiotemporal or self.forget_half_life > 0 or self.max_mass > 0)

    @property
    def resolved_state_rule(self) -> str:
        """The state rule in force: state_rule, with "auto" resolved by num_class."""
        if self.state_rule != "auto":
            return self.state_rule
        return "thresholds" if self.num_class == 2 else "largest_alpha"

    def state_rule_vector(self) -> tuple:
        """(rule, free_thresh, occupied_thresh, var_thresh) as the kernels read it (kernels.states)."""
        from ..kernels.states import state_rule_vector

        return state_rule_vector(self.resolved_state_rule, self.free_thresh, self.occupied_thresh, self.var_thresh)

    @property
    def extent_m(self) -> tuple:
        """Metres per axis the map covers."""
        if self.extent is not None:
            return tuple(float(v) for v in self.extent)
        return tuple(v * self.resolution / 0.1 for v in DEFAULT_EXTENT_AT_0_1[self.dim])

    @property
    def center_m(self) -> tuple:
        """Centre of the extent in metres."""
        return tuple(float(v) for v in (self.map_center or [0.0] * self.dim))

    # --- YAML -------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain dict of every field."""
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        """YAML text of every field."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def replace(self, **changes) -> "MapConfig":
        """A validated copy with some fields changed."""
        return MapConfig.from_dict({**self.to_dict(), **changes})

    @classmethod
    def from_dict(cls, values: dict, source: str = "config") -> "MapConfig":
        """Build from a dict; unknown keys raise ConfigError naming them."""
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: expected a mapping of parameter names, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown config field(s) {unknown}; known: {sorted(known)}")
        return cls(**values)

    @classmethod
    def from_yaml(cls, path) -> "MapConfig":
        """Load from a YAML file of parameter names."""
        return cls.from_dict(read_yaml_mapping(path), source=f"config file '{path}'")

    @classmethod
    def from_yaml_text(cls, text: str, source: str = "config") -> "MapConfig":
        """Parse YAML text written by to_yaml (as map files and manifests hold it)."""
        return cls.from_dict(parse_yaml_mapping(text, source), source=source)

    def save_yaml(self, path) -> None:
        """Write every field to a YAML file."""
        Path(path).write_text(self.to_yaml())


def parse_yaml_mapping(text: str, source: str) -> dict:
    """The mapping YAML text holds ({} for none); ConfigError naming source otherwise (one line)."""
    try:
        values = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{source} is not valid YAML: {first}") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: expected a mapping of parameter names, got {type(values).__name__}")
    return values


def read_yaml_mapping(path) -> dict:
    """The mapping a YAML config file holds; ConfigError naming the file otherwise."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read config file '{path}': {exc}") from None
    return parse_yaml_mapping(text, f"config file '{path}'")


def _finite(config, name):
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"config field '{name}' must be a finite number, got {value!r}")
    return float(value)


def _positive(config, *names):
    for name in names:
        if _finite(config, name) <= 0:
            raise ConfigError(f"config field '{name}' must be > 0, got {getattr(config, name)}")


# The original BGKOctoMap parameters (tibki's defaults differ: benchmarks/study_defaults.py).
ORIGINAL = dict(resolution=0.1, sf2=1.0, ell=0.2, free_resolution=0.5, free_margin=0.0, ds_resolution=0.1,
                free_thresh=0.3, occupied_thresh=0.7, var_thresh=1.0, prior_A=0.001, prior_B=0.001)
# What the BGKOctoMap authors used with their sim_structured data.
LA3DM_SIM_STRUCTURED = {**ORIGINAL, "max_range": 8.0, "var_thresh": 100.0}

PRESETS = {"original": ORIGINAL, "la3dm_sim_structured": LA3DM_SIM_STRUCTURED}


def preset(name: str, **changes) -> MapConfig:
    """A named parameter set (e.g. 'la3dm_sim_structured'), optionally with fields changed."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    return MapConfig(**{**PRESETS[name], **changes})
