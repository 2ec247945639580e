"""The paper's own results, for comparison only (SPEC §9).

Copied from Yu et al., J. Mar. Sci. Eng. 2022, 10(12), 1968, Table 3 (single faults) and
Table 4 (two faults in sequence), as in ``docs/paper_tables.csv``. None means the
paper's "/" (never isolated). These are single runs on an unpublished geometry and tuning:
targets for the shape of the result, not answers.
"""

from __future__ import annotations

#: Table 3: (fault, paper method, α_p) → (ε_d, ε_i)
TABLE3: dict[tuple[str, float], tuple[float, float | None]] = {
    ("S1", 1.00): (0.545, 0.625), ("S1", 0.98): (0.345, 0.585), ("S1", 0.95): (0.010, 0.565),
    ("S2", 1.00): (0.790, 1.140), ("S2", 0.98): (0.265, 0.790), ("S2", 0.95): (0.220, 0.635),
    ("S3", 1.00): (0.565, 0.645), ("S3", 0.98): (0.420, 0.610), ("S3", 0.95): (0.010, None),
    ("S4", 1.00): (0.430, 1.135), ("S4", 0.98): (0.325, 1.025), ("S4", 0.95): (0.009, 0.995),
}

#: Table 4: (pair, fault, α_p) → (ε_d, ε_i); the second fault's ε from the second onset.
TABLE4: dict[tuple[str, str, float], tuple[float, float]] = {
    ("S1+S2", "S1", 1.00): (0.545, 0.620), ("S1+S2", "S1", 0.98): (0.380, 0.580),
    ("S1+S2", "S2", 1.00): (0.760, 1.060), ("S1+S2", "S2", 0.98): (0.250, 0.785),
    ("S3+S4", "S3", 1.00): (0.560, 0.645), ("S3+S4", "S3", 0.98): (0.425, 0.610),
    ("S3+S4", "S4", 1.00): (0.475, 0.535), ("S3+S4", "S4", 0.98): (0.380, 0.510),
}
