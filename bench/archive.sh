#!/usr/bin/env bash
# Finished matrix runs kept in the repository, so a matrix that spans sessions survives the
# loss of the machine its runs/ was on (runs/ is not committed: checkpoints are large). Only
# what the report reads is kept: each finished run's config.toml and metrics.jsonl (gzipped).
#
#   bench/archive.sh save DIR...   every finished run of each matrix directory (e.g. runs/faithful)
#                                  into bench/archive/DIR/RUN/
#   bench/archive.sh restore       every archived run back where it was, with reed-exp's .done
#                                  marker, unless that run is there already
#   bench/archive.sh list          archived runs per matrix
#
# A restored run is finished: reed-exp skips it and `reed-report report` reads it; it has no
# checkpoint or weights (`reed-actor eval` needs the run itself).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
store=bench/archive
cmd=${1:-}
[ -n "$cmd" ] || { sed -n '2,13p' "$0" >&2; exit 2; }
shift

case "$cmd" in
  save)
    [ $# -ge 1 ] || { echo "archive.sh save: name the matrix directories (e.g. runs/faithful)" >&2; exit 2; }
    for dir in "$@"; do
      dir=${dir%/}
      [ -d "$dir" ] || { echo "archive.sh: $dir is not a directory" >&2; exit 1; }
      n=0
      for done in "$dir"/*.done; do
        [ -e "$done" ] || continue
        run=$(basename "$done" .done)
        src="$dir/$run"
        [ -f "$src/metrics.jsonl" ] && [ -f "$src/config.toml" ] || {
          echo "archive.sh: $src is marked done but has no metrics.jsonl or config.toml" >&2
          exit 1
        }
        dst="$store/$dir/$run"
        # A run archived under another matrix with this config (name and seed included) is
        # this run: an ablation's SAC baseline, copied from faithful's by bench/faithful.sh.
        # It is kept there, once.
        same=0
        for other in "$store"/runs/*/"$run"/config.toml; do
          [ -f "$other" ] && [ "$(dirname "$other")" != "$dst" ] && cmp -s "$other" "$src/config.toml" && same=1
        done
        [ "$same" = 1 ] && continue
        # (reed-exp's rule: a run that wrote its final weights finished. One restored from
        # the archive has none: it is archived already.)
        if [ ! -f "$src/actor.safetensors" ]; then
          [ -f "$dst/metrics.jsonl.gz" ] && continue
          echo "archive.sh: $src has no actor.safetensors: not finished" >&2
          exit 1
        fi
        mkdir -p "$dst"
        cp "$src/config.toml" "$dst/config.toml"
        gzip -9 -n -c "$src/metrics.jsonl" >"$dst/metrics.jsonl.gz.part"
        mv "$dst/metrics.jsonl.gz.part" "$dst/metrics.jsonl.gz"
        n=$((n + 1))
      done
      echo "archive.sh: $n finished runs of $dir in $store/$dir"
    done
    ;;
  restore)
    n=0
    while IFS= read -r gz; do
      arch=$(dirname "$gz")
      run=$(basename "$arch")
      dir=$(dirname "${arch#"$store"/}")
      dst="$dir/$run"
      if [ -e "$dir/$run.done" ] || [ -e "$dst/metrics.jsonl" ]; then continue; fi
      mkdir -p "$dst"
      cp "$arch/config.toml" "$dst/config.toml"
      gzip -d -c "$gz" >"$dst/metrics.jsonl"
      touch "$dir/$run.done"
      n=$((n + 1))
    done < <(find "$store" -name metrics.jsonl.gz 2>/dev/null | sort)
    echo "archive.sh: $n runs restored from $store"
    ;;
  list)
    find "$store" -name metrics.jsonl.gz 2>/dev/null | sed "s|^$store/||; s|/[^/]*/metrics.jsonl.gz$||" | sort | uniq -c
    ;;
  *) sed -n '2,13p' "$0" >&2; exit 2 ;;
esac
