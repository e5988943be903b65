"""The canonical 2D joint set every rig is mapped onto (see DESIGN.md 4.1).

shoulder = the upper-arm root joint, not the clavicle.
"""

CANONICAL_JOINTS = [
    "pelvis", "spine", "neck", "head",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_hip", "l_knee", "l_ankle", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_toe",
]
CANONICAL_PARENTS = [-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16]
