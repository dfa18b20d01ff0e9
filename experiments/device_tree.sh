#!/usr/bin/env bash
# The device tool sends the tracked tree with every call, within one carry's 64 MiB; the committed
# results (about 56 MiB) no longer fit beside a site pack, and no device job reads them.
#   light  untrack experiments/results/ and ignore it locally (.git/info/exclude): the next call
#          sends the code alone; the files stay on disk. Never commit while light.
#   full   track them again, as committed.
set -eu
cd "$(git rev-parse --show-toplevel)"
exclude=.git/info/exclude
case "${1:-}" in
  light)
    grep -qx /experiments/results/ "$exclude" || echo /experiments/results/ >> "$exclude"
    git rm -r -q --cached experiments/results ;;
  full)
    git reset -q -- experiments/results
    sed -i '\|^/experiments/results/$|d' "$exclude" ;;
  *) echo "usage: $0 light|full" >&2; exit 2 ;;
esac
echo "tracked files under experiments/results: $(git ls-files experiments/results | wc -l)"
