# Sourced by the other scripts: makes sure libtorch 2.13.0 (from PyPI) is in a
# cache outside the checkout and tells torch-sys where it is.
# The cache is reused when present: ${RWM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/rwm}.
set -euo pipefail
RWM_CACHE="${RWM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/rwm}"
TORCH_DIR="$RWM_CACHE/torch-2.13.0"
if [ ! -f "$TORCH_DIR/torch/lib/libtorch_cpu.so" ]; then
  echo "rwm: installing torch==2.13.0 from PyPI into $TORCH_DIR (about 5 GB, once)" >&2
  command -v python3 >/dev/null || { apt-get update -qq && apt-get install -y -qq python3 python3-pip; }
  rm -rf "$TORCH_DIR.partial"
  python3 -m pip install --quiet --no-input --disable-pip-version-check \
    --target "$TORCH_DIR.partial" torch==2.13.0
  mv "$TORCH_DIR.partial" "$TORCH_DIR"
fi
if ! command -v c++ >/dev/null; then
  apt-get update -qq && apt-get install -y -qq g++
fi
# torch-sys asks this python for the include and lib folders and checks the version;
# the build scripts bake the lib folder into the binaries' rpath.
export LIBTORCH_USE_PYTORCH=1
export PYTHONPATH="$TORCH_DIR${PYTHONPATH:+:$PYTHONPATH}"
