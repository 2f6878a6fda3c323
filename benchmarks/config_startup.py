"""CPU time (process_time) of what `rig run` does before the bus: import the CLI and load the packaged
config (median of 11, main and branch interleaved)."""
import statistics, subprocess, sys
CODE = ("import time; t=time.process_time(); import rig.cli; {imp}; c = L(); "
        "print((time.process_time()-t)*1e3)")
trees = {"main": ("/work/main/.venv/bin/python", "from rig.config.schema import load_config as L"),
         "cfg": ("/work/wt/cfg/.venv/bin/python", "from rig.config.load import load_config as L")}
res = {k: [] for k in trees}
for _ in range(11):
    for k, (py, imp) in trees.items():
        out = subprocess.run([py, "-c", CODE.format(imp=imp)], capture_output=True, text=True)
        res[k].append(float(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else float("nan"))
for k, v in res.items():
    print(f"{k}: median {statistics.median(v):.0f} ms, min {min(v):.0f} ms")
