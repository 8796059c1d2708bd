#!/usr/bin/env bash
# The installed package, away from the checkout: build a wheel, install it (with its render and demo extras,
# never torch) into a fresh venv in a temporary folder, run the main job there on the packaged default model,
# start `t2mjax demo` and check that it serves its page. Fails if torch is installed, or if torch or anything
# from tests/ or the checkout is imported (a sitecustomize in the venv lists the imported modules at exit).
# Usage: bash scripts/check_wheel.sh   (WORK=DIR keeps the venv and outputs there; default: a temporary folder)
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
PY=${PY:-.venv/bin/python}
WORK=${WORK:-$(mktemp -d /tmp/t2mjax-wheel-XXXXXX)}
PORT=${PORT:-8093}
step() { echo "== $*"; }
timed() { local start=$SECONDS; "$@"; echo "   ($((SECONDS - start)) s)"; }
mkdir -p "$WORK/dist" "$WORK/run"

step "wheel -> $WORK/dist (built from a copy of the source, so the checkout gets no build/ or egg-info)"
tar -c --exclude=./.venv --exclude=./runs --exclude=./out --exclude=./build --exclude=./dist --exclude='*.egg-info' \
    --exclude=__pycache__ --exclude=./.git --exclude=./bundles . | (mkdir -p "$WORK/src" && tar -x -C "$WORK/src")
timed "$PY" -m pip wheel --no-deps --no-build-isolation -q -w "$WORK/dist" "$WORK/src"
WHEEL=$(ls "$WORK"/dist/t2mjax-*.whl)
"$PY" - "$WHEEL" <<'EOF'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
model = [n for n in names if n.startswith("t2mjax/weights/t2mjax-small/")]
assert "t2mjax/weights/t2mjax-small/manifest.json" in model and "t2mjax/weights/t2mjax-small/CARD.md" in model, model
assert not [n for n in names if n.startswith("tests/")], "the wheel holds tests/"
print(f"   {len(names)} files, {len(model)} of them the default model")
EOF

step "fresh venv (no torch) -> $WORK/venv"
timed "$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
timed "$VPY" -m pip install -q -c constraints.txt "${WHEEL}[render,demo]"
if "$VPY" -m pip show torch >/dev/null 2>&1; then echo "FAIL: torch was installed into the venv"; exit 1; fi
SITE=$("$VPY" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
cat > "$SITE/sitecustomize.py" <<EOF
# check_wheel.sh: at exit, list every imported module from torch, tests or the checkout ($REPO).
import atexit, os, sys
def _report():
    bad = sorted(name for name, module in list(sys.modules.items())
                 if name.split(".")[0] in ("torch", "tests")
                 or str(getattr(module, "__file__", "") or "").startswith("$REPO/"))
    with open(os.environ.get("T2MJAX_IMPORT_REPORT", os.devnull), "a") as stream:
        stream.write("".join(f"{name}\n" for name in bad))
atexit.register(_report)
EOF
export T2MJAX_IMPORT_REPORT="$WORK/run/bad_imports.txt"
: > "$T2MJAX_IMPORT_REPORT"
cd "$WORK/run"  # away from the checkout: nothing of it is on sys.path
unset T2MJAX_BUNDLE
"$VPY" -c "import t2mjax, pathlib; p = pathlib.Path(t2mjax.__file__).resolve(); print('   t2mjax from', p.parent)
assert '$REPO' not in str(p)"

step "main job on the packaged default model (no --bundle)"
timed "$WORK/venv/bin/t2mjax" generate --caption "a person walks forward" --waypoints "0,0,0;100,1.5,4;199,0,8" \
    --frames 200 --out out/clip.npz --mp4 out/clip.mp4 --force
ls -l out/clip.npz out/clip.mp4

step "t2mjax demo on port $PORT"
"$WORK/venv/bin/t2mjax" demo --port "$PORT" > demo.log 2>&1 &
DEMO=$!
served=0
for _ in $(seq 1 120); do
    if curl -sf "http://127.0.0.1:$PORT/" -o page.html 2>/dev/null && grep -qi "<html" page.html; then served=1; break; fi
    if ! kill -0 "$DEMO" 2>/dev/null; then break; fi
    sleep 1
done
kill -TERM "$DEMO" 2>/dev/null || true
wait "$DEMO" 2>/dev/null || true
cat demo.log
if [ "$served" != 1 ]; then echo "FAIL: the demo did not serve its page"; exit 1; fi
grep -q "t2mjax demo: http://" demo.log || { echo "FAIL: the demo did not say where it serves"; exit 1; }
echo "   the demo served its page ($(wc -c < page.html) bytes)"

step "imports"
if [ -s "$T2MJAX_IMPORT_REPORT" ]; then echo "FAIL: imported from torch/tests/the checkout:"; sort -u "$T2MJAX_IMPORT_REPORT"; exit 1; fi
echo "   no torch, no tests/, nothing from the checkout"
echo "OK: the wheel runs the main job and the demo ($WORK)"
