#!/bin/bash
# Seeds an empty bandit-server data directory from the newest checkpoint, then (given a command)
# execs it. A replica that starts this way resumes the replicated log from the checkpoint's
# learner cursor instead of from the stream's first message (deploy/README.md, "Replicated").
#
#   seed-from-checkpoint.sh                       # k8s init container: seed, exit
#   seed-from-checkpoint.sh bandit-server ARGS    # compose entrypoint: seed, then exec the server
#
# DATA_DIR (default /var/lib/bandit/data): the server's data_dir. Left alone when it already
# holds a database (CURRENT exists): a replica restarting on its own volume resumes from its own
# cursor. CHECKPOINT_ROOT (default /var/lib/bandit-checkpoints): where take-checkpoint.sh writes;
# "latest" there is a symlink to the newest complete checkpoint. Without one the replica starts
# empty and reads the stream from its first message (fine while retention still holds it).
# The checkpoint is copied, never opened in place: a server opening it would write into it.
set -euo pipefail
data=${DATA_DIR:-/var/lib/bandit/data}
root=${CHECKPOINT_ROOT:-/var/lib/bandit-checkpoints}

if [ -e "$data/CURRENT" ]; then
  echo "seed: $data holds a database; resuming from its own cursor"
elif [ -e "$root/latest/CURRENT" ]; then
  src=$(readlink -f "$root/latest")
  tmp="$data.seeding"
  rm -rf "$tmp"
  mkdir -p "$tmp"
  cp -R "$src/." "$tmp/"  # not -a: ownership is the server user's either way (fsGroup, NFS)
  rm -rf "$data"
  mv "$tmp" "$data"  # whole or not at all: an interrupted copy is redone at the next start
  echo "seed: $data from checkpoint $src: $(cat "$src.json" 2>/dev/null || echo '(no manifest)')"
else
  echo "seed: no checkpoint under $root; starting empty (the stream from its first message)"
fi

if [ "$#" -gt 0 ]; then exec "$@"; fi
