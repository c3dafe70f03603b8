"""The hashed block layout: an unbounded map in dense memory, for backends without pointer SNodes.

Leaf blocks (leaf^dim voxels × channels) live in a pool field, slot after slot along axis 0;
a hash table (open addressing, linear probing) maps a block's coordinates to its slot. The
host decides which blocks a scatter touches, gives new ones slots and rebuilds the table
before the kernel runs, so kernels only read the table: Taichi has no atomic
compare-and-swap to insert into a hash table from many threads.
"""
import numpy as np
import taichi as ti

from .keys import pack_keys, unpack_keys

EMPTY = -1
BLOCK_BIAS = 0  # block coordinates are non-negative grid indices: packed as they are
HASH_PRIMES = (73856093, 19349663, 83492791)
def hash_blocks(blocks: np.ndarray, mask: int) -> np.ndarray:
    """Table position of each block (n, dim): the device's i32 hash, whose low bits int64 reproduces."""
    h = np.zeros(len(blocks), np.int64)
    for a in range(blocks.shape[1]):
        h ^= blocks[:, a].astype(np.int64) * HASH_PRIMES[a]
    return h & mask


def unique_blocks(blocks: np.ndarray) -> np.ndarray:
    """The distinct rows of blocks (n, dim) as int32, sorted (a 1-D unique of packed coordinates)."""
    return unpack_keys(np.unique(pack_keys(blocks, BLOCK_BIAS)), blocks.shape[1], BLOCK_BIAS).astype(np.int32)


def build_table(blocks: np.ndarray, size: int):
    """(keys (size, dim), slots (size,)) of a linear-probing table holding block i at slot i.

    Vectorised in rounds: every pending block tries its current position; of those that find
    it empty the first wins, the rest move on one position.
    """
    mask = size - 1
    slots = np.full(size, EMPTY, np.int32)
    position = hash_blocks(blocks, mask)
    pending = np.arange(len(blocks))
    while len(pending):
        pos = position[pending]
        empty = slots[pos] == EMPTY
        taken_pos, first = np.unique(pos[empty], return_index=True)
        slots[taken_pos] = pending[empty][first]
        placed = np.zeros(len(pending), bool)
        placed[np.flatnonzero(empty)[first]] = True
        pending = pending[~placed]
        position[pending] = (position[pending] + 1) & mask
    keys = np.zeros((size, blocks.shape[1]), np.int32)
    filled = slots != EMPTY
    keys[filled] = blocks[slots[filled]]
    return keys, slots


def blocks_touched(points: np.ndarray, inv_res: float, key_lo: np.ndarray, radius: float, leaf: int,
                   grid_voxels) -> np.ndarray:
    """Coordinates (n, dim) of the blocks holding any voxel within `radius` voxels of a point.

    Keys are floor(x · inv_res) in float64, as the kernels compute them; a radius > 0 widens
    the range by a voxel on each side, so rounding can only add a block, never miss one.
    """
    dim = points.shape[1]
    if len(points) == 0:
        return np.empty((0, dim), np.int32)
    scaled = points.astype(np.float64) * inv_res
    margin = radius + 1.0 if radius > 0 else 0.0
    hi_voxel = np.asarray(grid_voxels, np.int64) - 1
    lo = np.clip(np.floor(scaled - margin).astype(np.int64) - key_lo, 0, hi_voxel) // leaf
    hi = np.clip(np.floor(scaled + margin).astype(np.int64) - key_lo, 0, hi_voxel) // leaf
    # many points share a lowest block: reduce to one range per lowest block (the widest; a
    # superset of the blocks needed), then enumerate the blocks of each range
    packed = pack_keys(lo, BLOCK_BIAS)
    order = np.argsort(packed, kind="stable")
    first_lo, start = np.unique(packed[order], return_index=True)
    extent = np.maximum.reduceat((hi - lo)[order], start, axis=0)
    lo = unpack_keys(first_lo, dim, BLOCK_BIAS)
    offsets = np.stack(np.meshgrid(*[np.arange(int(extent[:, a].max()) + 1) for a in range(dim)],
                                   indexing="ij"), axis=-1).reshape(-1, dim)
    blocks = np.concatenate([lo[np.all(extent >= o, axis=1)] + o for o in offsets])
    return unique_blocks(blocks)


def column_bounds(points: np.ndarray) -> tuple:
    """(lo, hi): the points' smallest and largest coordinate per axis, float64 (column by column: numpy's
    min(axis=0) of an (N, 3) array is 4× slower). Non-empty points only."""
    return (np.array([points[:, a].min() for a in range(points.shape[1])], np.float64),
            np.array([points[:, a].max() for a in range(points.shape[1])], np.float64))


def blocks_in_box(points: np.ndarray, inv_res: float, key_lo: np.ndarray, radius: float, leaf: int,
                  grid_voxels, bounds: tuple = None) -> int:
    """An upper bound of len(blocks_touched(…)) from the points' bounding box alone (cheap); bounds: their
    column_bounds, when known."""
    if len(points) == 0:
        return 0
    margin = radius + 1.0 if radius > 0 else 0.0
    hi_voxel = np.asarray(grid_voxels, np.int64) - 1
    lo, hi = bounds if bounds is not None else column_bounds(points)
    lo, hi = lo * inv_res, hi * inv_res
    lo = np.clip(np.floor(lo - margin).astype(np.int64) - key_lo, 0, hi_voxel) // leaf
    hi = np.clip(np.floor(hi + margin).astype(np.int64) - key_lo, 0, hi_voxel) // leaf
    per_point = int(np.prod(np.minimum(hi - lo + 1, int(2 * margin) // leaf + 2 if margin else 1)))
    return int(min(float(np.prod(hi - lo + 1, dtype=np.float64)), float(len(points)) * per_point))


@ti.data_oriented
class HashedBlocks:
    """The block table of one hashed grid: block coordinates → pool slot, on the device and the host."""

    def __init__(self, builder: ti.FieldsBuilder, dim: int, capacity: int, leaf: int):
        self.dim, self.capacity, self.leaf = dim, capacity, leaf
        self.table_size = 1 << int(np.ceil(np.log2(2 * capacity)))  # load factor ≤ ½
        self.mask = self.table_size - 1
        self.table_key = ti.field(ti.i32)
        self.table_slot = ti.field(ti.i32)
        self.slot_block = ti.field(ti.i32)  # the block coordinates held by each slot
        builder.dense(ti.ij, (self.table_size, dim)).place(self.table_key)
        builder.dense(ti.i, self.table_size).place(self.table_slot)
        builder.dense(ti.ij, (capacity, dim)).place(self.slot_block)
        self.blocks = np.empty((0, dim), np.int32)  # host copy of slot_block[:used]
        self._packed = np.empty(0, np.int64)  # sorted packed coordinates of the blocks in use

    @property
    def used(self) -> int:
        """Slots in use."""
        return len(self.blocks)

    def missing(self, blocks: np.ndarray) -> np.ndarray:
        """The blocks (unique, n × dim) that have no slot yet."""
        return blocks[~np.isin(pack_keys(blocks, BLOCK_BIAS), self._packed, assume_unique=True)]

    def assign(self, blocks: np.ndarray) -> None:
        """Give new blocks (unique, without slots) the next slots; upload the table."""
        if len(self.blocks) + len(blocks) > self.capacity:
            raise ValueError(f"{len(self.blocks) + len(blocks)} blocks exceed the pool's {self.capacity}")
        self.blocks = np.concatenate([self.blocks, blocks.astype(np.int32)])
        self._packed = np.sort(np.concatenate([self._packed, pack_keys(blocks, BLOCK_BIAS)]))
        self.upload()

    def reset(self) -> None:
        """Forget every block (the pool must be zeroed by the caller)."""
        self.blocks = np.empty((0, self.dim), np.int32)
        self._packed = np.empty(0, np.int64)
        self.upload()

    def upload(self) -> None:
        """Write the host's blocks to the device table."""
        keys, slots = build_table(self.blocks, self.table_size)
        self.table_key.from_numpy(keys)
        self.table_slot.from_numpy(slots)
        slot_block = np.zeros((self.capacity, self.dim), np.int32)
        slot_block[:len(self.blocks)] = self.blocks
        self.slot_block.from_numpy(slot_block)

    @ti.func
    def _slot_of_block(self, block):
        """Pool slot of the block with these coordinates, or EMPTY (linear probing)."""
        h = 0
        for a in ti.static(range(self.dim)):
            h ^= block[a] * HASH_PRIMES[a]
        h &= self.mask
        slot = EMPTY
        probing = True
        while probing:
            s = self.table_slot[h]
            if s == EMPTY:
                probing = False
            else:
                same = True
                for a in ti.static(range(self.dim)):
                    if self.table_key[h, a] != block[a]:
                        same = False
                if same:
                    slot = s
                    probing = False
                h = (h + 1) & self.mask
        return slot

    @ti.func
    def _pool_index(self, I, block, slot):
        J = I - block * ti.static(self.leaf)
        J[0] += slot * ti.static(self.leaf)
        return J, slot != EMPTY

    @ti.func
    def locate(self, I):
        """(pool index, found) of the voxel at grid index I (I ≥ 0); found is False when its block has no slot."""
        block = I // ti.static(self.leaf)
        return self._pool_index(I, block, self._slot_of_block(block))

    @ti.func
    def near(self, I_lo):
        """Slots of the 2^dim blocks from the block of grid index I_lo up: a cache for locate_near, so
        that a training point probes the table 2^dim times, not once per voxel of its ℓ-ball."""
        base = I_lo // ti.static(self.leaf)
        slots = ti.Vector([EMPTY] * (2 ** self.dim))
        for k in ti.static(range(2 ** self.dim)):
            slots[k] = self._slot_of_block(base + ti.Vector([(k >> a) & 1 for a in range(self.dim)]))
        return slots

    @ti.func
    def locate_near(self, slots, I_lo, I):
        """locate(I) for a voxel at or above I_lo, through the slots near(I_lo) returned."""
        leaf = ti.static(self.leaf)
        block = I // leaf
        offset = block - I_lo // leaf
        k = 0
        cached = True
        for a in ti.static(range(self.dim)):
            if offset[a] < 0 or offset[a] > 1:
                cached = False
            k += offset[a] << a
        slot = EMPTY
        if cached:
            for j in ti.static(range(2 ** self.dim)):
                if k == j:
                    slot = slots[j]
        else:  # an ℓ-ball wider than a leaf block
            slot = self._slot_of_block(block)
        return self._pool_index(I, block, slot)

    @ti.func
    def grid_index(self, J):
        """Grid index of the voxel at pool index J."""
        leaf = ti.static(self.leaf)
        slot = J[0] // leaf
        I = J
        I[0] -= slot * leaf
        for a in ti.static(range(self.dim)):
            I[a] += self.slot_block[slot, a] * leaf
        return I
