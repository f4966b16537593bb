#!/usr/bin/env bash
# Carry a GPU host's compilation caches from one job to a fresh host, so that a
# fresh machine's first training call does not spend ~130 s compiling (2026-12-14: 153 s to
# the first evaluation on a fresh H100, ~20 s on the warm one with its caches).
#   bash benchmarks/gpu/cache.sh pack          # on the host, in the last job:
#                                              #   XLA's persistent cache + Warp's kernel cache
#                                              #   -> $OUT/gpucache.part.* (15 MiB parts)
#   bash benchmarks/gpu/cache.sh unpack DIR    # on a fresh machine, before any work: DIR holds
#                                              #   the parts, carried (e.g. .gpucache, git-ignored)
# The caches hit only for the same card kind, jax/XLA, CUDA and code (each entry is keyed on
# them); a miss costs nothing but the unpacking. MAX_PARTS (default 4) bounds what comes back:
# a batch host may return only a few files of bounded size per job.
set -euo pipefail
JAXCACHE=${ACTIONBENCH_JAX_CACHE:-/tmp/jaxcache}
warp_cache() {  # Warp's kernel cache folder (its default under ~/.cache/warp/<version>)
  python3 -c "import warp, warp.config; warp.config.quiet = True; warp.init(); print(warp.config.kernel_cache_dir)" 2>/dev/null | tail -1
}
case "${1:-}" in
  pack)
    out=${OUT:-/tmp/out}; mkdir -p "$out"
    dirs=()
    [ -d "$JAXCACHE" ] && dirs+=("$JAXCACHE")
    # WARP_CACHE=DIR names Warp's cache folder instead (empty: leave it out; the tests do)
    w=${WARP_CACHE-$(warp_cache || true)}; [ -n "$w" ] && [ -d "$w" ] && dirs+=("$w")
    [ ${#dirs[@]} -gt 0 ] || { echo "cache.sh: no cache to pack"; exit 0; }
    tmp=$(mktemp -d)
    tar -czf "$tmp/gpucache.tar.gz" -P "${dirs[@]}"
    size=$(stat -c %s "$tmp/gpucache.tar.gz")
    max=$(( ${MAX_PARTS:-4} * 15 * 1024 * 1024 ))
    if [ "$size" -gt "$max" ]; then
      echo "cache.sh: caches are $((size / 1048576)) MiB compressed, over MAX_PARTS=${MAX_PARTS:-4} x 15 MiB: not packed"
    else
      split -b 15M -d "$tmp/gpucache.tar.gz" "$out/gpucache.part."
      echo "cache.sh: packed ${dirs[*]} ($((size / 1048576)) MiB) -> $(ls "$out"/gpucache.part.* | wc -l) part(s) in $out"
    fi
    rm -rf "$tmp"
    ;;
  unpack)
    src=${2:?usage: cache.sh unpack DIR}
    ls "$src"/gpucache.part.* >/dev/null 2>&1 || { echo "cache.sh: no gpucache.part.* in $src"; exit 0; }
    # absolute paths as packed (-P): the same folders as on the machine that made them
    cat "$src"/gpucache.part.* | tar -xzf - -P
    echo "cache.sh: unpacked $(du -sh "$JAXCACHE" 2>/dev/null | cut -f1) of XLA cache into $JAXCACHE"
    ;;
  *)
    echo "usage: cache.sh pack | cache.sh unpack DIR" >&2; exit 2 ;;
esac
