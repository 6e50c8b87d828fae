# Sourced by the scripts: CHS_TARGET is cargo's target directory (CARGO_TARGET_DIR, a
# config's build.target-dir, or ./target), asked of cargo itself, so that the scripts find
# the binaries wherever cargo puts them. chs_bin debug|release prints the binary's path.
CHS_TARGET=$(cargo metadata --format-version 1 --no-deps 2>/dev/null |
  python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])' 2>/dev/null) ||
  CHS_TARGET=""
[ -n "$CHS_TARGET" ] || CHS_TARGET="${CARGO_TARGET_DIR:-$PWD/target}"
chs_bin() { echo "$CHS_TARGET/$1/chs"; }
