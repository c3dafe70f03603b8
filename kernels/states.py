"""Voxel states and state rules: the constants every layer shares (Taichi-free)."""

FREE, OCCUPIED, UNKNOWN = 0, 1, 2
STATE_NAMES = ("free", "occupied", "unknown")

# State rules (kernels/posterior.py says what each decides) and the positions of a state-rule vector.
THRESHOLDS, LARGEST_ALPHA = 0, 1
STATE_RULE_IDS = {"thresholds": THRESHOLDS, "largest_alpha": LARGEST_ALPHA}
RULE, FREE_THRESH, OCCUPIED_THRESH, VAR_THRESH = 0, 1, 2, 3


def state_rule_vector(rule: str, free_thresh: float, occupied_thresh: float, var_thresh: float) -> tuple:
    """The state-rule vector the kernels read, (rule id, free_thresh, occupied_thresh, var_thresh), for
    rule "thresholds" or "largest_alpha" (a tuple; np.float32 array it for host kernels)."""
    return (float(STATE_RULE_IDS[rule]), float(free_thresh), float(occupied_thresh), float(var_thresh))
