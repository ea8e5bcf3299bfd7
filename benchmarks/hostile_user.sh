#!/usr/bin/env bash
# The hostile user's tries (the reliability issue's items 1-10), run one after another in a
# scratch folder: each prints the command, its exit status, how many lines it wrote to stderr
# and the first of them. A refusal is one line and exit 2; nothing should print a traceback.
#   bash benchmarks/hostile_user.sh [SCRATCH]     (about 10 minutes on the 2-core CPU)
set -uo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
g="$repo/.venv/bin/goalgebra"
py="$repo/.venv/bin/python"
work="${1:-$(mktemp -d)}"
mkdir -p "$work" && cd "$work" || exit 1
echo "scratch: $work"

try() {  # try LABEL CMD...: run, report rc, stderr lines and the first, flag tracebacks
  local label="$1"; shift
  "$@" >out.txt 2>err.txt
  local rc=$?
  local lines; lines=$(wc -l <err.txt)
  local tb=""; grep -q Traceback err.txt && tb="  TRACEBACK"
  printf '%s\n  rc=%s, stderr %s line(s)%s: %s\n' "$label" "$rc" "$lines" "$tb" \
    "$(head -c 300 err.txt | head -1)"
}

echo "== 1. kill -9 while a checkpoint is being written, then resume, start afresh, evaluate"
rm -rf R
for i in 1 2 3; do
  "$g" train-values --run R --max-steps 3000 --checkpoint-every 200 --eval-every 100000 \
    --quiet $([ -d R ] && echo --resume) >/dev/null 2>&1 &
  pid=$!
  # wait for a new checkpoint in the making (a .partial- folder a kill did not leave), then
  # kill at once
  stale="$(ls -a R 2>/dev/null | grep '^.partial-')"
  for _ in $(seq 3000); do
    [ -n "$(ls -a R 2>/dev/null | grep '^.partial-' | grep -vxF "${stale:-none}")" ] && break
    kill -0 $pid 2>/dev/null || break
    sleep 0.05
  done
  kill -9 $pid 2>/dev/null && echo "  killed (kill $i) with: $(ls -a R | tr '\n' ' ')"
  wait $pid 2>/dev/null
done
try "  train-values --resume after the kills" "$g" train-values --run R --max-steps 3000 \
  --checkpoint-every 200 --eval-every 100000 --quiet --resume
try "  evaluate the resumed run" "$g" evaluate --policy learned --run R --episodes 10 \
  --tasks "pickup_red and pickup_ball"
echo "  metrics rows (header + one per eval): $(wc -l <R/metrics.csv)"

echo "== 2. two serial runs into one folder at once"
rm -rf D2
"$g" serial --trials 3 --tasks 2 --out D2 --quiet >first.txt 2>&1 &
first=$!
sleep 3
try "  the second run" "$g" serial --trials 3 --tasks 2 --out D2 --quiet
wait $first; echo "  the first run: rc=$?"
echo "  trials in trials.jsonl: $($py -c "import json,sys; print([json.loads(l)['trial'] for l in open('D2/trials.jsonl')])")"

echo "== 3. a partial last line in trials.jsonl (disk full while appending)"
rm -rf D3
(ulimit -f 1; "$g" serial --trials 2 --tasks 1 --out D3 --quiet >/dev/null 2>d3.txt)
echo "  under ulimit -f 1: rc=$?, $(head -1 d3.txt | head -c 200)"
echo "  trials.jsonl: $(wc -c <D3/trials.jsonl) bytes"
try "  plot of the folder" "$g" plot D3 --out D3/figures
try "  rerun of the folder" "$g" serial --trials 2 --tasks 1 --out D3 --quiet
echo "  trials now: $($py -c "import json; print([json.loads(l)['trial'] for l in open('D3/trials.jsonl')])")"

echo "== 4. long and non-UTF-8 missions to a saved translator"
rm -rf M && "$g" finetune --mission "pick up the red ball" --out M --quiet >/dev/null 2>&1
long="$(printf 'pick up the red ball %.0s' {1..200})"
try "  translate, 1,000 words" "$g" translate --model M "$long"
try "  translate, bytes ff fe" "$g" translate --model M $'\xff\xfe'
try "  follow, 1,000 words" "$g" follow --model M "$long"
try "  follow, bytes ff fe" "$g" follow --model M $'\xff\xfe'
try "  follow, two objects with and" "$g" follow --model M "pick up the red ball and the blue key"

echo "== 5. a translator folder without its tokenizer files"
rm -rf M5 && cp -r M M5 && rm -f M5/ckpt-*/tokenizer*.json
try "  translate" "$g" translate --model M5 "pick up the red ball"

echo "== 6. deep expressions"
try "  parse, 401 conjuncts" "$g" parse "pickup_red$(printf ' and pickup_red%.0s' $(seq 400))"
try "  parse, 500 nested not" "$g" parse "$(printf 'not (%.0s' $(seq 500))pickup_red$(printf ')%.0s' $(seq 500))"
try "  evaluate --tasks, 401 conjuncts" "$g" evaluate --episodes 2 \
  --tasks "pickup_red$(printf ' and pickup_red%.0s' $(seq 400))"

echo "== 7. disk full while saving"
rm -rf R7 D7
(ulimit -f 1000; "$g" train-values --run R7 --max-steps 1200 --checkpoint-every 1100 \
  --eval-every 100000 --quiet >/dev/null 2>r7.txt)
echo "  train-values under ulimit -f 1000: rc=$?, stderr $(wc -l <r7.txt) line(s), $(grep -c Traceback r7.txt) traceback(s): $(head -1 r7.txt | head -c 200)"
echo "  left in R7: $(ls -a R7 2>/dev/null | tr '\n' ' ')"
(ulimit -f 1000; "$g" serial --trials 1 --tasks 1 --out D7 --save-models --quiet >/dev/null 2>d7.txt)
echo "  serial --save-models under ulimit -f 1000: rc=$?, stderr $(wc -l <d7.txt) line(s), $(grep -c Traceback d7.txt) traceback(s): $(head -1 d7.txt | head -c 200)"
echo "  left in D7: $(ls -a D7 2>/dev/null | tr '\n' ' ')"

echo "== 8. JSON that parses but holds wrong contents; NaN weights with a matching checksum"
spoil() {  # spoil NAME PYTHON: a copy of the finished run R with its manifest edited
  rm -rf "$1" && cp -r R "$1"
  $py - "$1" "$2" <<'EOF'
import glob, json, sys
folder, edit = sys.argv[1], sys.argv[2]
path = sorted(glob.glob(f"{folder}/ckpt-*/manifest.json"))[-1]
m = json.load(open(path))
exec(edit)
json.dump(m, open(path, "w"))
EOF
}
spoil S1 'm = [1, 2, 3]'
try "  manifest [1,2,3], resume" "$g" train-values --run S1 --resume --quiet
spoil S2 'm["meta"]["config"]["hidden"] = "abc"'
try "  config hidden \"abc\", evaluate" "$g" evaluate --policy learned --run S2 --episodes 2
spoil S3 'm["meta"]["config"]["device"] = "/etc/passwd"'
try "  config device /etc/passwd, resume" "$g" train-values --run S3 --resume --quiet
spoil S4 'm["meta"].pop("rng", None); [s.pop("rng", None) for s in m["meta"].values() if isinstance(s, dict)]'
try "  state without rng, resume" "$g" train-values --run S4 --resume --max-steps 3400 --quiet
rm -rf S5 && cp -r R S5
$py - <<'EOF'
import glob, hashlib, json
import torch
from safetensors.torch import load_file, save_file
path = sorted(glob.glob("S5/ckpt-*/model.safetensors"))[-1]
tensors = load_file(path)
save_file({k: torch.full_like(v, float("nan")) for k, v in tensors.items()}, path)
manifest = path.rsplit("/", 1)[0] + "/manifest.json"
m = json.load(open(manifest))
m["files"]["model.safetensors"] = hashlib.sha256(open(path, "rb").read()).hexdigest()
json.dump(m, open(manifest, "w"))
EOF
try "  NaN weights, checksum matching, evaluate" "$g" evaluate --policy learned --run S5 --episodes 2
try "  NaN weights, checksum matching, resume" "$g" train-values --run S5 --resume --quiet
rm -rf M8 && cp -r M M8
$py - <<'EOF'
import glob, hashlib, json
path = glob.glob("M8/ckpt-*/translator.json")[0]
d = json.load(open(path))
d["config"]["min_confidence"] = -1
json.dump(d, open(path, "w"))
manifest = path.rsplit("/", 1)[0] + "/manifest.json"
m = json.load(open(manifest))
m["files"]["translator.json"] = hashlib.sha256(open(path, "rb").read()).hexdigest()
json.dump(m, open(manifest, "w"))
EOF
try "  translator min_confidence -1, checksum matching" "$g" translate --model M8 \
  "pick up the red ball"

echo "== 9. sizes"
try "  train-values --num-envs 0" "$g" train-values --run R9 --num-envs 0 --quiet
try "  serial --tasks 0" "$g" serial --tasks 0 --out D9 --quiet

echo "== 10. smaller"
huge="$(printf 'word %.0s' $(seq 10000))"
"$g" parse "$huge" >/dev/null 2>e10.txt; echo "  parse, 10,000 words: rc=$?, error $(wc -c <e10.txt) bytes: $(head -c 160 e10.txt)"
try "  parse \"pick up the\"" "$g" parse "pick up the"
try "  follow --grammar-parser \"pick up the\"" "$g" follow --grammar-parser "pick up the"
try "  follow --gif /proc/x.gif" "$g" follow --grammar-parser "pick up the red ball" --gif /proc/x.gif
try "  evaluate --policy learned --room-size 9 on a 7-room run" "$g" evaluate --policy learned \
  --run R --room-size 9 --episodes 2

echo "== 11. missions in time"
try "  parse \"pickup_red then then pickup_key\"" "$g" parse "pickup_red then then pickup_key"
try "  follow \"pick up a box, then\"" "$g" follow --grammar-parser "pick up a box, then"
try "  follow, 4 stages" "$g" follow --grammar-parser \
  "pick up a box, then a key, then a ball, then a box"
try "  follow, 3 stages in a 5-room with 4 distractors" "$g" follow --grammar-parser \
  "pick up a box, then a key, then a ball" --room-size 5 --distractors 4
try "  evaluate, an unsatisfiable stage" "$g" evaluate --tasks "pickup_red then pickup_red and pickup_blue"
$py - <<'EOF'
import argparse
from goalgebra.cli import build_parser
sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
bare = [f"{name} {a.dest}" for name, p in sub.choices.items() for a in p._actions
        if not a.help and a.dest != "help"]
print(f"  options without help text, over {len(sub.choices)} commands: {len(bare)} {bare[:5]}")
EOF
