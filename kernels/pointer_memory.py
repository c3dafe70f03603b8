"""What the pointer SNodes of a process hold, and whether a scatter may grow them.

Taichi 1.7.4 on the CPU allocates the nodes of pointer SNodes in chunks of 16,384 elements from one
runtime memory pool, and that pool segfaults (no Python exception) once it has handed out about
2 GiB, however much memory the machine has. Measured here (benchmarks/results/pointer_memory.md): a
3-D occupancy map (4 KB leaf blocks, 64 MB chunks) held 480,000 blocks and crashed at 500,000; with
4 classes (8 KB blocks) 200,000 held and 250,000 crashed; two maps of different class counts crash at
the same total; the hashed layout's dense pool (allocated apart) held 700,000 blocks. The memory is
never returned, not even by destroying a tree (taichi #5777), so the ledger counts every pointer tree
the process ever built. (The "16-30 trees" crash noted in kernels/grid.py is most likely this limit too:
every tree's first chunk of leaf blocks alone is 32-128 MB.)

So before a kernel may activate blocks, `check_growth` adds what the blocks could need, chunk by chunk
and level by level, to what the pool holds now (Taichi reports each SNode's allocated elements), and
refuses with numbers and ways out when the sum passes POINTER_BYTES_LIMIT.
"""
import numpy as np
import taichi as ti

# Elements per allocation chunk of a pointer SNode's children (Taichi 1.7.4's NodeManager: 16 Ki,
# halved while a chunk would exceed 128 MiB).
CHUNK_ELEMENTS = 16 * 1024
MAX_CHUNK_BYTES = 128 * 1024 ** 2
# Per SNode, Taichi allocates list managers (1 MiB each: an element list, and three in a pointer's
# node manager) and, once a struct-for has walked it, a 4 MiB chunk of the element list.
PER_SNODE_BYTES = 5 * 1024 ** 2
PER_POINTER_BYTES = 3 * 1024 ** 2 + 2 * 64 * 1024
# Where the pool is refused: below the ~2 GiB at which it crashed, leaving room for what is not counted.
POINTER_BYTES_LIMIT = int(1.875 * 1024 ** 3)

_retired_bytes = 0  # what destroyed trees still hold (never returned)


def applies() -> bool:
    """Whether the limit applies: the CPU backends (CUDA preallocates device memory of its own)."""
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)


def _chunk_elements(element_bytes: int) -> int:
    n = CHUNK_ELEMENTS
    while n > 1 and n * element_bytes > MAX_CHUNK_BYTES:
        n //= 2
    return n


def _chunked(elements: int, element_bytes: int) -> int:
    per_chunk = _chunk_elements(element_bytes)
    return -(-int(elements) // per_chunk) * per_chunk * element_bytes


def arena_bytes(arena) -> int:
    """Bytes the pool gave this arena's pointer SNodes (chunk-rounded) plus their fixed overhead."""
    prog = ti.lang.impl.get_runtime().prog
    total = len(arena.levels) * (PER_SNODE_BYTES + PER_POINTER_BYTES) + PER_SNODE_BYTES  # (+ the leaf)
    for level, child_bytes in zip(arena.levels, _child_sizes(arena)):
        total += _chunked(prog.get_snode_num_dynamically_allocated(level.ptr), child_bytes)
    return total


def _child_sizes(arena) -> list:
    """Bytes of one child of each pointer level, top first (the next level's node, then the leaf block):
    Taichi's cell size of a pointer SNode, the element its node manager allocates."""
    return [level.ptr.cell_size_bytes for level in arena.levels]


def growth_bytes(arena, new_blocks: int) -> int:
    """Most bytes activating new_blocks leaf blocks can take from the pool (each may need a new node at
    every level above it, and chunks are allocated whole)."""
    if new_blocks <= 0:
        return 0
    prog = ti.lang.impl.get_runtime().prog
    extra = 0
    for level, child_bytes in zip(arena.levels, _child_sizes(arena)):
        held = prog.get_snode_num_dynamically_allocated(level.ptr)
        extra += _chunked(held + new_blocks, child_bytes) - _chunked(held, child_bytes)
    return extra


def held_bytes(arenas) -> int:
    """What the pointer trees of this process hold: the live arenas' and the destroyed ones'."""
    return _retired_bytes + sum(arena_bytes(a) for a in arenas if a.tree is not None and a.pointer_levels)


def retire(arena) -> None:
    """Record what a pointer arena about to be destroyed keeps holding (Taichi never returns it)."""
    global _retired_bytes
    if arena.pointer_levels and arena.tree is not None and applies():
        _retired_bytes += arena_bytes(arena)


class PointerMemoryError(ValueError):
    """Blocks a pointer grid cannot activate without passing the pool's limit."""

    def __init__(self, message: str, need: int, held: int, limit: int, blocks: int = 0):
        super().__init__(message)
        self.need, self.held, self.limit, self.blocks = need, held, limit, blocks

    @property
    def figures(self) -> str:
        """The numbers in a few words."""
        return (f"{self.need / 2 ** 30:.2f} GiB more beside the {self.held / 2 ** 30:.2f} GiB held, over "
                f"{self.limit / 2 ** 30:.2f} GiB")


def _held_and_growth(arena, arenas, new_blocks: int) -> tuple:
    """(bytes the pointer trees hold, bytes activating new_blocks leaf blocks of arena could add)."""
    return held_bytes(arenas), growth_bytes(arena, new_blocks)


def fits(arena, arenas, new_blocks: int, limit: int = POINTER_BYTES_LIMIT) -> bool:
    """Whether activating new_blocks leaf blocks of arena keeps the pointer trees within `limit`."""
    return not applies() or sum(_held_and_growth(arena, arenas, new_blocks)) <= limit


def check_growth(arena, arenas, new_blocks: int, limit: int = POINTER_BYTES_LIMIT) -> None:
    """Raise PointerMemoryError when activating new_blocks leaf blocks of arena could pass `limit`."""
    if not applies():
        return
    held, need = _held_and_growth(arena, arenas, new_blocks)
    if held + need <= limit:
        return
    raise PointerMemoryError(
        f"the pointer layout would need up to {new_blocks} more blocks of {arena.leaf_block_bytes} bytes "
        f"({need / 2 ** 30:.2f} GiB) beside the {held / 2 ** 30:.2f} GiB its pointer trees hold, over "
        f"{limit / 2 ** 30:.2f} GiB: Taichi 1.7.4's pointer memory crashes near 2 GiB in a process "
        f"whatever the machine has. Use the hashed layout (--layout hashed, up to TIBKI_DENSE_BYTES), a "
        f"smaller --max-range, a coarser --resolution, or tiles (--tile-size)", need, held, limit, new_blocks)


def new_blocks_among(arena, coords: np.ndarray) -> int:
    """How many of these leaf-block coordinates (n, dim) (field block indices) are not active yet."""
    if len(coords) == 0:
        return 0
    if arena.channels:  # the leaf pointer also has the channel axis (one cell along it)
        coords = np.column_stack([coords, np.zeros(len(coords), coords.dtype)])
    return int(_count_inactive(arena.levels[-1], np.ascontiguousarray(coords, np.int32)))


@ti.kernel
def _count_inactive(blocks: ti.template(), coords: ti.types.ndarray(dtype=ti.i32, ndim=2)) -> ti.i64:
    dim = ti.static(len(blocks.shape))
    total = ti.cast(0, ti.i64)
    for n in range(coords.shape[0]):
        B = ti.Vector([coords[n, a] for a in ti.static(range(dim))])
        if not ti.is_active(blocks, B):
            total += 1
    return total
