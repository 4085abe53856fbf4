import json, numpy as np
from pathlib import Path
F = Path("/tmp/safety/fx"); S = Path("/work/wt-safety/sample_slices")
m = np.eye(4); m[0] = 0
(F/"t_sing.json").write_text(json.dumps({"format": "workbench.transform/1", "matrix": m.tolist()}))
m = np.eye(4); m[0,0] = np.nan
(F/"t_nan.json").write_text(json.dumps({"format": "workbench.transform/1", "matrix": m.tolist()}))
d = json.loads((S/"truth_ct.json").read_text())
d["contours"] = [c for c in d["contours"] if c["label"] == "radius" and 4 <= c["slice"] <= 7]
pts = d["contours"][1]["points"]; n = len(pts)
# bow-tie: swap two quarter arcs
d["contours"][1]["points"] = pts[: n // 4] + pts[n // 2: 3 * n // 4] + pts[n // 4: n // 2] + pts[3 * n // 4:]
(F/"selfx.json").write_text(json.dumps(d))
