#!/bin/bash
# Takes a checkpoint of one replica (any: replicas are identical at equal cursors) into the
# shared checkpoint volume, records the server's answer beside it, points "latest" at it, and
# keeps the newest $KEEP. Run by the bandit-checkpoint CronJob, or by hand:
#   BANDIT_SERVER=host:50051 take-checkpoint.sh
# The server writes the checkpoint itself (its checkpoint_root must be this same volume, at the
# same path); this script only names it and maintains "latest".
#
# BANDIT_SERVER (required): a replica's gRPC address. CHECKPOINT_ROOT (default
# /var/lib/bandit-checkpoints). KEEP (default 24). BANDIT_TOKEN_FILE: an admin token, when the
# servers have tokens_file (CreateCheckpoint is an admin RPC).
set -euo pipefail
server=${BANDIT_SERVER:?set BANDIT_SERVER=host:port}
root=${CHECKPOINT_ROOT:-/var/lib/bandit-checkpoints}
keep=${KEEP:-24}
name=$(date -u +%Y%m%dT%H%M%SZ)
auth=()
if [ -n "${BANDIT_TOKEN_FILE:-}" ]; then auth=(--token_file="$BANDIT_TOKEN_FILE"); fi

banditctl checkpoint "$root/$name" --server="$server" "${auth[@]}" --json > "$root/.$name.json"
mv "$root/.$name.json" "$root/$name.json"  # {"directory","learner_cursor","size_bytes",...}
ln -sfn "$name" "$root/.latest"
mv -T "$root/.latest" "$root/latest"  # atomic: a seeding replica sees the old or the new one
echo "checkpoint $root/$name: $(cat "$root/$name.json")"

# Prune: the newest $keep checkpoint directories (names sort by time) and their manifests.
mapfile -t old < <(find "$root" -mindepth 1 -maxdepth 1 -type d -name '20*Z' | sort | head -n -"$keep")
for d in "${old[@]}"; do rm -rf "$d" "$d.json"; done
