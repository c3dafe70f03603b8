"""A map stored as spatial tiles (one map file each) listed by a manifest.json."""
import json
from pathlib import Path

import numpy as np

from ..core.config import MapConfig
from ..core.errors import MapFileError
from ..kernels.keys import row_groups
from ..core.voxels import Posterior, VoxelTable
from .tasks import tile_of_keys

MANIFEST = "manifest.json"  # the file that lists a tiled map's tiles
TILED_FORMAT = "tibki-tiled-map"
TILED_VERSION = 1


def is_tiled(path) -> bool:
    """Whether path is a tiled map: a manifest.json or a folder holding one."""
    path = Path(path)
    return path.name == MANIFEST or (path.is_dir() and (path / MANIFEST).is_file())


class TiledMap:
    """Read access to a tiled map: info, extract, query, and the exports (which call extract);
    a tibki.io.readable.ReadableMap, like BKIMap.

    Tiles are loaded one at a time into a Taichi map and freed again, so a query or an export
    needs one tile's memory at a time plus its result."""

    def __init__(self, path):
        path = Path(path)
        self.manifest_path = path / MANIFEST if path.is_dir() else path
        try:
            manifest = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError) as exc:
            raise MapFileError(f"cannot read tiled-map manifest '{self.manifest_path}': {exc}") from None
        if manifest.get("format") != TILED_FORMAT or manifest.get("version") != TILED_VERSION:
            raise MapFileError(f"'{self.manifest_path}' is not a tibki tiled-map manifest of version {TILED_VERSION}")
        self.config = MapConfig.from_yaml_text(manifest["config"])
        self.tile_voxels = np.asarray(manifest["tile_voxels"], np.int64)
        self.tiles = manifest["tiles"]
        self.scans_inserted = int(manifest.get("scans", 0))
        self.dim, self.num_class, self.resolution = self.config.dim, self.config.num_class, self.config.resolution
        missing = [t["file"] for t in self.tiles if not (self.manifest_path.parent / t["file"]).is_file()]
        if missing:
            raise MapFileError(f"tiled map '{self.manifest_path}' lacks tile files {missing[:5]}"
                               f"{' …' if len(missing) > 5 else ''}")

    def destroy(self) -> None:
        """Nothing to free: tiles are loaded and freed per call (here for the ReadableMap interface)."""

    def _load(self, entry):
        from ..core.map import BKIMap

        return BKIMap.load(self.manifest_path.parent / entry["file"])

    def info(self) -> dict:
        """Tiles, voxels and bounds, from the manifest alone."""
        voxels = sum(t["voxels"] for t in self.tiles)
        lo = np.min([t["key_lo"] for t in self.tiles], axis=0) if self.tiles else np.zeros(self.dim)
        hi = np.max([t["key_hi"] for t in self.tiles], axis=0) if self.tiles else np.zeros(self.dim)
        return {"tiles": len(self.tiles), "voxels": voxels, "scans": self.scans_inserted,
                "tile_size_m": (self.tile_voxels * self.resolution).tolist(),
                "bounds_m": [(lo * self.resolution).tolist(), (hi * self.resolution).tolist()]}

    def extract(self) -> VoxelTable:
        """Every observed voxel of every tile, as one table."""
        tables = []
        for entry in self.tiles:
            bki_map = self._load(entry)
            try:
                tables.append(bki_map.extract())
            finally:
                bki_map.destroy()
        if not tables:
            raise MapFileError(f"tiled map '{self.manifest_path}' has no tiles")
        post = Posterior(**{name: np.concatenate([getattr(t.posterior, name) for t in tables])
                            for name in vars(tables[0].posterior)})
        return VoxelTable(np.concatenate([t.keys for t in tables]), np.concatenate([t.counts for t in tables]),
                          post, self.resolution, tables[0].priors)

    def query(self, points) -> Posterior:
        """Posterior of the voxel at each point, tile by tile (points in no tile: the prior)."""
        from ..core.map import BKIMap

        points = np.asarray(points, np.float32).reshape(-1, self.dim)
        tile_index = tile_of_keys(np.floor(points / self.resolution), self.tile_voxels)
        by_tile = {tuple(t["tile"]): t for t in self.tiles}
        parts = []
        for tile, rows in row_groups(tile_index):
            entry = by_tile.get(tile)
            bki_map = self._load(entry) if entry else BKIMap(self.config)
            try:
                parts.append((rows, bki_map.query(points[rows])))
            finally:
                bki_map.destroy()
        fields = {}
        for name in Posterior.__dataclass_fields__:
            sample = getattr(parts[0][1], name)
            column = np.empty(len(points), sample.dtype)
            for rows, post in parts:
                column[rows] = getattr(post, name)
            fields[name] = column
        return Posterior(**fields)
