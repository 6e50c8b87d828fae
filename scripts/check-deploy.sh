#!/usr/bin/env bash
# Checks the deployment files without a Docker engine (scripts/compose-test.sh runs them
# on one):
# 1. docker/docker-compose.yml through a real Compose parser (docker-compose 1.29's
#    `config`, from PyPI into .tools/venv), and the service's port, volume, restart policy,
#    healthcheck and required token in what it resolved; the same for the cluster's
#    docker/docker-compose.cluster.yml (three nodes, PostgreSQL, HAProxy), and
#    docker/haproxy.cfg through `haproxy -c` when HAProxy is installed;
# 2. docker/Dockerfile's build stage runs the same set-up and build commands as the
#    README's run command (scripts/run.sh), those commands produce every file the runtime
#    stage copies, and the `prebuilt` target copies the same files from the checkout.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
VENV=.tools/venv
die() { echo "check-deploy: $*" >&2; exit 1; }
if [ ! -x "$VENV/bin/docker-compose" ]; then
  [ -x "$VENV/bin/pip" ] || python3 -m venv "$VENV" || die "python3 -m venv failed: install python3-venv"
  # 1.29.2 pins PyYAML<6, which no longer builds; its parser runs on current versions.
  "$VENV/bin/pip" install --quiet --no-deps "docker-compose==1.29.2" \
    && "$VENV/bin/pip" install --quiet pyyaml jsonschema docopt texttable python-dotenv \
      docker dockerpty distro websocket-client requests \
    || die "cannot install docker-compose from PyPI (network?)"
fi
# Without a token compose must refuse to start.
if CHS_TOKENS= "$VENV/bin/docker-compose" -f docker/docker-compose.yml config >/dev/null 2>&1; then
  die "docker/docker-compose.yml starts without CHS_TOKENS"
fi
resolved=$(CHS_TOKENS=check-deploy "$VENV/bin/docker-compose" -f docker/docker-compose.yml config) \
  || die "docker/docker-compose.yml is not a valid Compose file"
"$VENV/bin/python" - "$resolved" <<'PY' || die "the compose file lacks something the service needs"
import sys, yaml
doc = yaml.safe_load(sys.argv[1])
svc = doc["services"]["chs"]
assert svc["build"]["dockerfile"] == "docker/Dockerfile", svc["build"]
assert any(p["target"] == 8080 for p in svc["ports"]), svc["ports"]
assert any(v.startswith("chs-data:/var/lib/chs") for v in svc["volumes"]), svc["volumes"]
assert "chs-data" in doc["volumes"]
assert svc["restart"] == "unless-stopped"
assert svc["healthcheck"]["test"] == ["CMD", "chs", "healthcheck"]
assert svc["environment"]["CHS_TOKENS"] == "check-deploy", "the token is not taken from CHS_TOKENS"
assert svc["build"].get("target") == "runtime", svc["build"]
print("check-deploy: compose file valid (service chs, port 8080, volume chs-data, healthcheck, token required)")
PY
# The cluster: docker/docker-compose.cluster.yml through the same parser, refused without
# its secrets, and in what it resolved: three nodes on the one PostgreSQL, each with its own
# node id and advertised address, HAProxy in front, every service with a healthcheck.
cluster=docker/docker-compose.cluster.yml
for missing in CHS_TOKENS CHS_DB_PASSWORD; do
  if env CHS_TOKENS=t CHS_DB_PASSWORD=p "$missing=" "$VENV/bin/docker-compose" -f "$cluster" config >/dev/null 2>&1; then
    die "$cluster starts without $missing"
  fi
done
resolved=$(CHS_TOKENS=check-deploy CHS_DB_PASSWORD=pw "$VENV/bin/docker-compose" -f "$cluster" config) \
  || die "$cluster is not a valid Compose file"
"$VENV/bin/python" - "$resolved" <<'PY' || die "the cluster compose file lacks something the cluster needs"
import sys, yaml
doc = yaml.safe_load(sys.argv[1])
s = doc["services"]
assert set(s) == {"postgres", "chs1", "chs2", "chs3", "proxy"}, sorted(s)
for name, svc in s.items():
    assert svc.get("healthcheck", {}).get("test"), f"{name} has no healthcheck"
    assert svc["restart"] == "unless-stopped", name
ids, ads = set(), set()
for n in ("chs1", "chs2", "chs3"):
    e = s[n]["environment"]
    assert e["CHS_STORE"] == "postgres://chs:pw@postgres:5432/chs", e["CHS_STORE"]
    assert e["CHS_TOKENS"] == "check-deploy"
    ids.add(e["CHS_NODE_ID"]); ads.add(e["CHS_ADVERTISE"])
    assert s[n]["depends_on"]["postgres"]["condition"] == "service_healthy", n
    assert s[n]["build"]["dockerfile"] == "docker/Dockerfile"
    assert s[n]["healthcheck"]["test"] == ["CMD", "chs", "healthcheck"]
assert len(ids) == 3 and len(ads) == 3, (ids, ads)
p = s["proxy"]
assert p["build"]["dockerfile"] == "docker/Dockerfile.cluster" and p["build"]["target"] == "haproxy"
assert {p["environment"][f"CHS_NODE{i}"] for i in (1, 2, 3)} == {"chs1:8080", "chs2:8080", "chs3:8080"}
assert all(p["depends_on"][n]["condition"] == "service_healthy" for n in ("chs1", "chs2", "chs3"))
assert any(x["target"] == 8080 for x in p["ports"]), p["ports"]
assert s["postgres"]["build"]["target"] == "postgres"
assert any(v.startswith("chs-postgres:/var/lib/chs-postgres") for v in s["postgres"]["volumes"])
print("check-deploy: cluster compose file valid (postgres, chs1..3 on it with their own node ids and addresses, proxy; healthchecks; secrets required)")
PY
# The proxy's configuration through HAProxy's own check, when HAProxy is installed.
if command -v haproxy >/dev/null || [ -x /usr/sbin/haproxy ]; then
  HAPROXY=$(command -v haproxy || echo /usr/sbin/haproxy)
  CHS_PROXY_BIND=127.0.0.1:8080 CHS_NODE1=127.0.0.1:8081 CHS_NODE2=127.0.0.1:8082 CHS_NODE3=127.0.0.1:8083 \
    "$HAPROXY" -c -q -f docker/haproxy.cfg || die "docker/haproxy.cfg is refused by $HAPROXY"
  echo "check-deploy: docker/haproxy.cfg valid for $("$HAPROXY" -v | head -1)"
else
  echo "check-deploy: haproxy not installed: docker/haproxy.cfg checked by the cluster test only"
fi
# The cluster images' files exist where their Dockerfile copies them from.
for src in $(awk '/^COPY /{print $2}' docker/Dockerfile.cluster); do
  [ -e "$src" ] || die "docker/Dockerfile.cluster copies $src, which does not exist"
done
# The build stage's commands, in order, must be the README's.
build_cmds=$(awk '/^FROM .* AS build/{b=1;next} /^FROM /{b=0} b' docker/Dockerfile \
  | tr '\n' ' ' | sed 's/\\ */ /g' | grep -o 'bash scripts/setup.sh\|cargo build --release --locked --bin chs' | tr '\n' ';')
run_cmds=$(grep -o 'bash scripts/setup.sh\|cargo build --release --locked --bin chs' scripts/run.sh | tr '\n' ';')
[ "$build_cmds" = "bash scripts/setup.sh;cargo build --release --locked --bin chs;" ] \
  || die "the Dockerfile's build stage does not run setup.sh then the release build: $build_cmds"
[ "$build_cmds" = "$run_cmds" ] || die "Dockerfile ($build_cmds) and scripts/run.sh ($run_cmds) differ"
grep -q 'bash scripts/run.sh' README.md || die "the README does not show scripts/run.sh"
grep -q 'HEALTHCHECK' docker/Dockerfile || die "the Dockerfile has no HEALTHCHECK"
grep -q '^USER chs' docker/Dockerfile || die "the Dockerfile does not drop root"
# Run those commands here and check that the runtime stage's sources exist.
bash scripts/setup.sh >/dev/null
cargo build --release --locked --bin chs --quiet
for src in $(grep -o 'COPY --from=build /src/[^ ]*' docker/Dockerfile | sed 's|COPY --from=build /src/||'); do
  [ -e "$src" ] || die "the runtime stage copies $src, which the build commands did not produce"
done
# The prebuilt target copies the same files to the same places, from the checkout.
stage_copies() {
  awk -v s="$1" '$0 ~ "^FROM .* AS "s"$"{b=1;next} /^FROM /{b=0} b && /^COPY /{print $(NF-1), $NF}' docker/Dockerfile
}
runtime=$(stage_copies runtime | sed 's|^--from=build /src/||;s|^/src/||')
prebuilt=$(stage_copies prebuilt | sed 's|^\${CHS_BINARY}|target/release/chs|')
[ -n "$runtime" ] && [ "$(echo "$runtime" | awk '{print $2}')" = "$(echo "$prebuilt" | awk '{print $2}')" ] \
  || die "the prebuilt and runtime targets install different files: $prebuilt vs $runtime"
for src in $(echo "$prebuilt" | awk '{print $1}'); do
  [ -e "$src" ] || die "the prebuilt target copies $src, which the build commands did not produce"
done
# ... and .dockerignore (read by docker-py's own matcher) keeps them in the build context.
"$VENV/bin/python" - $(echo "$prebuilt" | awk '{print $1}') <<'PY' || die ".dockerignore leaves out what the prebuilt target copies"
import sys
from docker.utils.build import exclude_paths
patterns = [l.strip() for l in open(".dockerignore") if l.strip() and not l.startswith("#")]
included = exclude_paths(".", patterns)
missing = [src for src in sys.argv[1:] if src not in included]
assert not missing, missing
assert not any(p.startswith((".git/", "target/debug/")) for p in included), "the context holds .git or target/debug"
PY
"$(chs_bin release)" healthcheck --help >/dev/null || die "the binary has no healthcheck command"
echo "check-deploy: the Dockerfile's build commands are the README's and produce what it copies"
