#!/bin/bash
# docs/results.md §3.30 (session 9, framebright): the runs behind scripts/brightness_tables.py, in the order they ran
# (/work/runs9/fb/run{4,5,6}.sh joined; run3.sh ran the `none` bit-identity runs /work/runs9/fb/{H,K}-planar-none the same way).
# Resumable: a run with a results.json is skipped.
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
N="nice -n 10 /work/main/.venv/bin/python -m nerfels.cli"
P=/work/runs9/pairs; B=/work/runs9/fb
H="../shared/data/hololens-000 --pairs $P/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
K="../shared/data/7scenes-redkitchen --pairs $P/kitchen-20.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress"
S="/work/runs9/demo-room --pairs $P/synth-20.csv --features gt --keypoint-noise 8 --workers 1 --threads 1 --no-progress"
E="$B/room-exposure --pairs $B/pairs/synth-18-q.csv --features gt --keypoint-noise 8 --workers 1 --threads 1 --no-progress"
W="$B/room-wb --pairs $B/pairs/synth-18-q.csv --features gt --keypoint-noise 8 --workers 1 --threads 1 --no-progress"
G="--start gt --option preset=noise --option reprojection=false"
HN="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens"
SN="--method nerfels --model assets/demo/model.pt --inversion-cache $B/inv-room"
KN="--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache $B/inv-kitchen"
# The planted rooms: the 18 synth-20 pairs whose query is never a reference; their queries' colours
# scaled (clipped to [0, 1]) by an exposure (gain 1.3, bias -0.05) or a white balance; all else linked.
[ -d $B/room-wb ] || /work/main/.venv/bin/python - <<'PY'
import csv, os, numpy as np
from PIL import Image
os.chdir("/work/runs9")
r = list(csv.DictReader(open("pairs/synth-20.csv")))
refs = {x["ref"] for x in r}
keep = [x for x in r if x["query"] not in refs]
os.makedirs("fb/pairs", exist_ok=True)
with open("fb/pairs/synth-18-q.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(r[0])); w.writeheader(); w.writerows(keep)
qs = {x["query"] for x in keep}
for name, (g, b) in {"room-exposure": ([1.3] * 3, [-0.05] * 3), "room-wb": ([1.2, 1.0, 0.8], [0.02, -0.03, 0.05])}.items():
    d = f"fb/{name}"; os.makedirs(d, exist_ok=True)
    for fn in os.listdir("demo-room"):
        dst = os.path.join(d, fn)
        if os.path.lexists(dst): continue
        if fn.endswith(".color.png") and fn.split(".")[0] in qs:
            im = np.asarray(Image.open(os.path.join("demo-room", fn))).astype(np.float64) / 255
            Image.fromarray(np.round(np.clip(im * np.array(g) + np.array(b), 0, 1) * 255).astype(np.uint8)).save(dst)
        else:
            os.symlink(os.path.abspath(os.path.join("demo-room", fn)), dst)
PY
run() { out=$B/$1; shift; [ -f $out/results.json ] && return; /usr/bin/time -f "$out %U user %e wall" $N eval "$@" --out $out 2>&1 | tail -1; }
for b in frame frame-rgb; do for seq in H K S; do eval "A=\$$seq"; run $seq-planar-$b $A --method planar $G --option brightness=$b; done; done
run H-nerfels-frame $H $HN $G --option brightness=frame
run H-simulated-frame $H --method simulated $G --option brightness=frame
for b in none frame frame-rgb; do for seq in E W; do eval "A=\$$seq"; run $seq-planar-$b $A --method planar $G --option brightness=$b; done; done
V=frame-rgb
# item 4: from PnP, the default preset (fast), with V (without: main's defaults, /work/wt-defaults/runs/d9/*-mean)
run Hp-planar-fast-$V $H --method planar --option brightness=$V
run Hp-nerfels-fast-$V $H $HN --option brightness=$V
run Kp-planar-fast-$V $K --method planar --option brightness=$V
run Sp-planar-fast-$V $S --method planar --option brightness=$V
run Sp-nerfels-fast-$V $S $SN --option brightness=$V
run Kp-nerfels-fast-$V $K $KN --option brightness=$V
# item 4: from PnP, preset=noise, with and without
for seq in H K S; do eval "A=\$$seq"
  run ${seq}p-planar-noise-none $A --method planar --option preset=noise
  run ${seq}p-planar-noise-$V $A --method planar --option preset=noise --option brightness=$V
done
# item 3 rest
run H-nerfels-frame-rgb $H $HN $G --option brightness=frame-rgb
run H-simulated-frame-rgb $H --method simulated $G --option brightness=frame-rgb
run H-planar-patch $H --method planar $G --option brightness=patch
run K-simulated-frame-rgb $K --method simulated $G --option brightness=frame-rgb
run S-simulated-frame-rgb $S --method simulated $G --option brightness=frame-rgb
run S-nerfels-frame-rgb $S $SN $G --option brightness=frame-rgb
run K-planar-patch $K --method planar $G --option brightness=patch
run S-planar-patch $S --method planar $G --option brightness=patch
run K-nerfels-frame-rgb $K $KN $G --option brightness=frame-rgb
