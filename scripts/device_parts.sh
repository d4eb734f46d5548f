#!/usr/bin/env bash
# Repack the wheels that ../shared/tools/gpu-wheels downloaded (.devwheels/parts/p*) into the 4 parts of
# <= 56 MiB that docs/RESULTS.md's device calls carry (.gpu/p1..p4, git-ignored), plus the source tarball
# .gpu/src/src.tgz of HEAD:
#   p1, p2: warp-lang's first two pieces; p3: its third piece and tensorstore; p4: mujoco (core, studio, glfw,
#   PyOpenGL for 3-D views), mujoco-mjx, flax, optax, orbax, brax and the small pure-Python rest.
# Left out: what the GPU host already has (matplotlib, pillow and their compiled dependencies) and what nothing
# here imports (opencv is only used by scripts/render_compare.py; the gRPC / aiohttp / cryptography / uvloop
# extras of orbax's and brax's dependencies). The device call that carries p4 joins warp's pieces and installs
# everything with `pip install --no-index --no-deps --target /tmp/site`.
set -euo pipefail
src=${1:-.devwheels/parts}
[ -d "$src" ] || { echo "no $src: run ../shared/tools/gpu-wheels first" >&2; exit 1; }
warp=$(cd "$src" && ls */warp_lang-*.whl.p00)
w=${warp#*/}; w=${w%.p00}
[ -z "$(ls "$src"/*/"$w".p03 2> /dev/null)" ] || { echo "warp-lang has more than 3 pieces: repack by hand" >&2; exit 1; }
rm -rf .gpu && mkdir -p .gpu/p1 .gpu/p2 .gpu/p3 .gpu/p4 .gpu/src
cp "$src"/*/"$w".p00 .gpu/p1/
cp "$src"/*/"$w".p01 .gpu/p2/
cp "$src"/*/"$w".p02 "$src"/*/tensorstore-*.whl .gpu/p3/
for f in "$src"/*/*.whl; do
  case $(basename "$f") in
    opencv* | cryptography* | uvloop* | grpcio* | aiohttp* | matplotlib* | pillow* | contourpy* | fonttools* | kiwisolver* | tensorstore*) ;;
    *) cp "$f" .gpu/p4/ ;;
  esac
done
git archive --format=tar.gz -o .gpu/src/src.tgz HEAD mjxcath scripts pyproject.toml README.md
for p in .gpu/*; do  # each part's size, printed and checked in one pass
  mib=$(du -sm "$p" | cut -f1)
  printf '%s\t%s\n' "$mib" "$p"
  [ "$p" = .gpu/src ] || [ "$mib" -le 56 ] || { echo "$p is over 56 MiB" >&2; exit 1; }
done
