#!/usr/bin/env bash
# Stops what tests/slurm/start.sh started (slurmd, slurmctld; munged is left for others), and
# waits until they are gone, so a start right after finds none half-stopped.
pkill -x slurmd || true
pkill -x slurmctld || true
for _ in $(seq 1 100); do
  pgrep -x slurmd >/dev/null || pgrep -x slurmctld >/dev/null || exit 0
  sleep 0.1
done
echo "tests/slurm/stop.sh: slurmd or slurmctld still running after 10 s" >&2
exit 1
