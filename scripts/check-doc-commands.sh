#!/usr/bin/env bash
# Runs every command shown in README.md and docs/guide/*.md, as written, and fails naming the
# file, line and command of each one that does not succeed.
#
# Convention (the same in every file):
#   - In a ```console block, each line that starts with "$ " is a command; a line ending in "\"
#     continues on the next one. Other lines of the block are sample output and are not checked.
#   - ```text, ```sh, ```toml and every other block are never run.
#   - An HTML comment on its own line changes the next command only:
#       <!-- doc-check: skip REASON -->         not run; the reason is printed
#       <!-- doc-check: timeout N -->           allow N s (default: DOC_CHECK_TIMEOUT_S or 60)
#       <!-- doc-check: exit N -->              the command must exit with status N (default 0)
#       <!-- doc-check: until-stopped N -->     a command that runs until stopped (the node): it
#                                               is started in the background, must still be
#                                               running after N s, keeps running while the
#                                               file's next commands run, and at the next
#                                               "stop" mark (or the file's end) gets SIGTERM
#                                               and must then exit with status 0
#       <!-- doc-check: stop -->                stop what until-stopped started, here
#
# Each file's commands run in order, in one fresh temporary directory that holds links to the
# repository's configs/, msgs/, scripts/, tests/ and examples/ (so `configs/paper_L72.toml` means
# what it means in a checkout), with `faultmargin` on PATH: $FAULTMARGIN_BIN if set, else the
# release build (`cargo build --release`, which this script runs when that binary is missing).
#
# Usage: scripts/check-doc-commands.sh [FILE.md...]   (default: README.md docs/guide/*.md)
set -uo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
cd "$repo" || exit 2

default_timeout_s="${DOC_CHECK_TIMEOUT_S:-60}"
stop_grace_s=30

if [ -n "${FAULTMARGIN_BIN:-}" ]; then
  bin="$FAULTMARGIN_BIN"
else
  bin="${CARGO_TARGET_DIR:-$repo/target}/release/faultmargin"
  if [ ! -x "$bin" ]; then
    cargo build --release --quiet || { echo "doc-check: cargo build --release failed" >&2; exit 1; }
  fi
fi
[ -x "$bin" ] || { echo "doc-check: no faultmargin binary at $bin" >&2; exit 1; }
bin_dir="$(mktemp -d)"
ln -s "$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")" "$bin_dir/faultmargin"
export PATH="$bin_dir:$PATH"
export RUST_LOG="${RUST_LOG:-rustdds=error}"

if [ "$#" -gt 0 ]; then files=("$@"); else files=(README.md docs/guide/*.md); fi

# Prints one record per command: LINE<TAB>MARK<TAB>COMMAND (MARK: "-" or "kind arg").
extract() {
  awk '
    BEGIN { in_console = 0; in_other = 0; mark = "-"; cont = 0 }
    /^[[:space:]]*```/ {
      if (in_console || in_other) { in_console = 0; in_other = 0; next }
      if ($0 ~ /^[[:space:]]*```console[[:space:]]*$/) in_console = 1; else in_other = 1
      next
    }
    in_other { next }
    !in_console {
      if (match($0, /<!-- doc-check: [^>]*-->/)) {
        m = substr($0, RSTART + 16, RLENGTH - 16 - 4)
        sub(/[[:space:]]+$/, "", m)
        if (m == "stop") printf "%d\tstop\t\n", NR; else mark = m
      }
      next
    }
    {
      line = $0
      if (cont) {
        sub(/^[[:space:]]+/, "", line)
        cmd = cmd " " line
      } else if (line ~ /^\$ /) {
        start = NR; cmd = substr(line, 3)
      } else {
        next
      }
      if (cmd ~ /\\$/) { sub(/[[:space:]]*\\$/, "", cmd); cont = 1; next }
      cont = 0
      gsub(/\t/, " ", mark); gsub(/\t/, " ", cmd)
      printf "%d\t%s\t%s\n", start, mark, cmd
      mark = "-"
    }
  ' "$1"
}

failures=0
total=0
skipped=0
started_s=$SECONDS

fail() { # file line command why
  echo "doc-check: FAIL $1:$2: $3" >&2
  echo "           $4" >&2
  failures=$((failures + 1))
}

# Stops what until-stopped left running, newest first, and checks that each stopped cleanly.
# SIGTERM, not SIGINT: a background job of a non-interactive shell starts with SIGINT ignored.
stop_background() { # file
  local i pid line cmd waited status
  for ((i = ${#bg_pids[@]} - 1; i >= 0; i--)); do
    pid="${bg_pids[$i]}"
    IFS=$'\t' read -r line cmd <<<"${bg_desc[$i]}"
    echo "doc-check: stop $1:$line: $cmd"
    kill -TERM "$pid" 2>/dev/null
    waited=0
    while kill -0 "$pid" 2>/dev/null && [ "$waited" -lt "$stop_grace_s" ]; do
      sleep 1
      waited=$((waited + 1))
    done
    if kill -0 "$pid" 2>/dev/null; then
      kill -KILL "$pid" 2>/dev/null
      wait "$pid" 2>/dev/null
      fail "$1" "$line" "$cmd" "still running ${stop_grace_s}s after SIGTERM"
    else
      wait "$pid"
      status=$?
      [ "$status" -eq 0 ] || fail "$1" "$line" "$cmd" "exit status $status when stopped; its output: $(tail -5 "$work/.bg.$line.log")"
    fi
  done
  bg_pids=()
  bg_desc=()
}

for file in "${files[@]}"; do
  [ -f "$file" ] || { echo "doc-check: FAIL $file: no such file" >&2; failures=$((failures + 1)); continue; }
  work="$(mktemp -d)"
  for d in configs msgs scripts tests examples; do
    [ -e "$repo/$d" ] && ln -s "$repo/$d" "$work/$d"
  done
  bg_pids=()
  bg_desc=()
  while IFS=$'\t' read -r line mark cmd; do
    total=$((total + 1))
    kind="${mark%% *}"
    arg="${mark#* }"
    [ "$arg" = "$mark" ] && arg=""
    timeout_s="$default_timeout_s"
    want_exit=0
    case "$kind" in
      -) ;;
      stop)
        stop_background "$file"
        total=$((total - 1))
        continue ;;
      skip)
        echo "doc-check: skip $file:$line: $cmd ($arg)"
        skipped=$((skipped + 1))
        continue ;;
      timeout) timeout_s="$arg" ;;
      exit) want_exit="$arg" ;;
      until-stopped)
        echo "doc-check: start $file:$line: $cmd (must run ${arg}s)"
        (cd "$work" && exec bash -c "$cmd") >"$work/.bg.$line.log" 2>&1 &
        pid=$!
        sleep "$arg"
        if kill -0 "$pid" 2>/dev/null; then
          bg_pids+=("$pid")
          bg_desc+=("$line"$'\t'"$cmd")
        else
          wait "$pid"
          fail "$file" "$line" "$cmd" "stopped (status $?) before ${arg}s; its output: $(tail -5 "$work/.bg.$line.log")"
        fi
        continue ;;
      *)
        fail "$file" "$line" "$cmd" "unknown doc-check mark '$mark'"
        continue ;;
    esac
    echo "doc-check: run  $file:$line: $cmd"
    out="$(cd "$work" && timeout --signal=TERM --kill-after=10 "$timeout_s" bash -c "$cmd" 2>&1)"
    status=$?
    if [ "$status" -eq 124 ] || [ "$status" -eq 137 ]; then
      fail "$file" "$line" "$cmd" "did not finish within ${timeout_s}s; last output: $(printf '%s\n' "$out" | tail -5)"
    elif [ "$status" -ne "$want_exit" ]; then
      fail "$file" "$line" "$cmd" "exit status $status, expected $want_exit; last output: $(printf '%s\n' "$out" | tail -5)"
    fi
  done < <(extract "$file")
  stop_background "$file"
  rm -rf "$work"
done
rm -rf "$bin_dir"

echo "doc-check: $total commands, $skipped skipped, $failures failed, $((SECONDS - started_s)) s"
[ "$failures" -eq 0 ]
