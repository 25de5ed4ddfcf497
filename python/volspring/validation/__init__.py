"""Research code: the paper's evaluation and the checks behind the reports
in docs/ (not part of the library's face; nothing in the library imports it).

- :mod:`.validate`: the experiments of ``volspring validate`` and the report;
- :mod:`.figures`: drawing only (matplotlib), from results it is given;
- :mod:`.fem`: the linear-elastic FEM reference (scikit-fem);
- :mod:`.stability`: the stable time-step table (docs/stability.md);
- :mod:`.experiments`: the paper's modulus extraction (Table 1).
- :mod:`.peers`: ``volspring bench --peers``, the cost of a step against MuJoCo and
  Bullet on the same scenes (docs/performance.md); :mod:`.peer_engines` builds them.
"""
