#!/usr/bin/env bash
# The watchdog against a broken camera signal, for results/watchdog.md: its limits (in
# configs/guide.toml) were chosen on a tuning set of rendered frames (episode seed base 1002,
# every time of day and weather); this scores them on that set and on the held-out set (seed
# base 1, the perception held-out recipe), each clean and under every corruption.
#
#   scripts/watchdog-results.sh        # renders what is missing, then writes results/watchdog.md
set -euo pipefail
cd "$(dirname "$0")/.."
WAYGUARD=${WAYGUARD:-target/release/wayguard}
DATA=${DATA:-$HOME/.cache/wayguard/data}
render() { # folder, seed base, frames, val-every
    if [[ ! -f $1/.complete ]]; then
        rm -rf "$1"
        "$WAYGUARD" dataset gen --scenario mixed --frames "$3" --size 512x260 --every 10 \
            --per-sequence 5 --val-every "$4" --seed "$2" --out "$1"
        touch "$1/.complete"
    fi
}
render "$DATA/watchdog-tune" 1002 600 0
render "$DATA/sim-val" 1 500 1
out=results/watchdog.md
{
    echo "# The watchdog against a broken camera signal"
    echo
    echo "Made by \`scripts/watchdog-results.sh\` (commit $(git rev-parse --short HEAD)). Each"
    echo "clean frame and each corruption of it is judged by the watchdog's image checks, as the"
    echo "pipeline asks before perception runs (\`wayguard eval watchdog\`). A missed frame is one"
    echo "frame: guidance, once withdrawn, comes back only after \`recovery_frames\` (5) good"
    echo "frames in a row, so a broken stream restores it only if five frames in a row are missed."
    echo
    echo "## Held-out frames (episode seed base 1, never used to choose a limit)"
    echo
    "$WAYGUARD" eval watchdog --data "$DATA/sim-val" --split val --frames 500 \
        --out results/watchdog-heldout.json
    echo
    echo "## Tuning frames (episode seed base 1002: the limits were chosen on these)"
    echo
    "$WAYGUARD" eval watchdog --data "$DATA/watchdog-tune" --split train --frames 600
} >"$out.partial"
mv "$out.partial" "$out"
echo "wrote $out and results/watchdog-heldout.json"
