#!/usr/bin/env bash
# Check scripts/farm/submit.sh on a real Slurm: a single-node cluster on loopback (Debian's
# slurm-wlm and munge), nginx as the shared cache, fixtures/pipelines/orbit.toml as the job
# (2 preparation steps, 16 bands of 8 frames, 8 merges). Passes when the collected frames are
# byte-identical to a local `vtex build` and the collect job ran only the merges.
# Needs root (munged, slurmd); installs slurm-wlm and nginx when missing. Takes about a minute.
# Usage: scripts/farm/check-local-slurm.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
need=()
command -v slurmctld > /dev/null || need+=(slurm-wlm)
[ -x /usr/sbin/nginx ] || need+=(nginx)
if [ ${#need[@]} -gt 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" > /dev/null
fi
cargo build --release -q
T=$(mktemp -d)
chmod 755 "$T"
cleanup() {
    [ -f "$T/slurmd.pid" ] && kill "$(cat "$T/slurmd.pid")" 2> /dev/null || true
    [ -f "$T/slurmctld.pid" ] && kill "$(cat "$T/slurmctld.pid")" 2> /dev/null || true
    [ -f "$T/nginx.pid" ] && kill "$(cat "$T/nginx.pid")" 2> /dev/null || true
    sleep 1
    rm -rf "$T"
}
trap cleanup EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# The cache: nginx with WebDAV PUT on a free port.
CPORT=$(free_port)
mkdir -p "$T/cache" "$T/ngtmp"; chmod 777 "$T/cache" "$T/ngtmp"
cat > "$T/nginx.conf" <<CONF
worker_processes 1;
pid $T/nginx.pid;
error_log $T/nginx.log;
events { worker_connections 64; }
http {
  access_log off;
  client_body_temp_path $T/ngtmp/body; proxy_temp_path $T/ngtmp/proxy; fastcgi_temp_path $T/ngtmp/fcgi;
  uwsgi_temp_path $T/ngtmp/uwsgi; scgi_temp_path $T/ngtmp/scgi;
  client_max_body_size 0;
  server { listen 127.0.0.1:$CPORT; root $T/cache;
    location / { dav_methods PUT; create_full_put_path on; dav_access user:rw group:rw all:r; } }
}
CONF
nginx -c "$T/nginx.conf" -p "$T"
CACHE=http://127.0.0.1:$CPORT

# The cluster: munge, slurmctld and slurmd on this host, ports chosen free.
mkdir -p /run/munge
pgrep -x munged > /dev/null || munged --force 2> /dev/null
mkdir -p "$T/slurm/state" "$T/slurm/spool"
export SLURM_CONF=$T/slurm.conf
cat > "$SLURM_CONF" <<CONF
ClusterName=vtexcheck
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$T/slurm/state
SlurmdSpoolDir=$T/slurm/spool
SlurmctldPidFile=$T/slurmctld.pid
SlurmdPidFile=$T/slurmd.pid
SlurmctldLogFile=$T/slurmctld.log
SlurmdLogFile=$T/slurmd.log
SlurmctldPort=$(free_port)
SlurmdPort=$(free_port)
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
NodeName=localhost CPUs=$(nproc) RealMemory=2000 State=UNKNOWN
PartitionName=farm Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 50); do sinfo -h -o %t 2> /dev/null | grep -q idle && break; sleep 0.2; done
sinfo

# The farm run, then the same manifest built here without any cache, to compare.
LAST=$(scripts/farm/submit.sh fixtures/pipelines/orbit.toml "$CACHE" "$T/work" "$T/farm")
echo "submitted; the collect job is $LAST"
for _ in $(seq 600); do
    squeue -h | grep -q . || break
    sleep 0.5
done
sacct_state=$(scontrol show job "$LAST" 2> /dev/null | grep -o 'JobState=[A-Z]*' || true)
[ -f "$T/work/collect.json" ] || { cat "$T/work/logs/"*.out; echo "check: the collect job wrote nothing ($sacct_state)"; exit 1; }
target/release/vtex build fixtures/pipelines/orbit.toml --no-cache --out "$T/local" -q
python3 - "$T" <<'PY'
import json, pathlib, sys
t = pathlib.Path(sys.argv[1])
c = json.load(open(t / "work/collect.json"))
ran = sorted(s["name"] for s in c["steps"] if s["status"] == "ran")
cached = sorted(s["name"] for s in c["steps"] if s["status"] == "cached")
assert all(n.startswith("shot-") and "tile" not in n for n in ran), f"collect ran {ran}"
assert len(ran) == 8 and len(cached) == 18, (ran, cached)
tasks = sorted((t / "work").glob("task-*"))
assert len(tasks) == 16, tasks
frames = sorted((t / "local/out/orbit").glob("shot.????.png"))
assert len(frames) == 8
for f in frames:
    farm = t / "farm/out/orbit" / f.name
    assert farm.read_bytes() == f.read_bytes(), f"{f.name} differs"
print(f"check: 16 array tasks rendered the bands; the collect job took {len(cached)} steps from the cache and ran the {len(ran)} merges; all 8 frames byte-identical to a local build")
PY
