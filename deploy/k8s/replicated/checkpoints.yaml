# Checkpoints for catch-up and backup: one volume shared by every replica (their checkpoint_root)
# and by the CronJob that takes one every hour from any ready replica and keeps the newest 24.
# ReadWriteMany needs a storage class that offers it (NFS, CephFS, EFS, Filestore, ...). Without
# one: set checkpoint_root to a directory on each replica's own volume (/var/lib/bandit/checkpoints:
# hard links, no copy) and copy checkpoints off with `kubectl cp` (deploy/README.md, "Replicated").
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: bandit-checkpoints
  labels:
    app.kubernetes.io/name: bandit-replica
spec:
  accessModes: ["ReadWriteMany"]
  # storageClassName: nfs-client
  resources:
    requests:
      # ~ (KEEP + 1) x one replica's data directory: checkpoints on another file system are copies.
      storage: 200Gi
---
apiVersion: batch/v1
kind: CronJob
metadata:
  name: bandit-checkpoint
  labels:
    app.kubernetes.io/name: bandit-replica
    app.kubernetes.io/component: checkpoint
spec:
  # Hourly. The stream's retention (max_age) must exceed this interval plus the time a replica
  # takes to copy and open a checkpoint, with margin, or a seeded replica finds its cursor gone.
  schedule: "17 * * * *"
  concurrencyPolicy: Forbid
  successfulJobsHistoryLimit: 3
  failedJobsHistoryLimit: 3
  jobTemplate:
    spec:
      backoffLimit: 2
      template:
        metadata:
          labels:
            app.kubernetes.io/name: bandit-checkpoint
        spec:
          restartPolicy: Never
          automountServiceAccountToken: false
          enableServiceLinks: false
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            fsGroup: 10001
            seccompProfile:
              type: RuntimeDefault
          containers:
            - name: checkpoint
              image: bandit-server:latest # has banditctl
              imagePullPolicy: IfNotPresent
              command: ["/bin/bash", "/opt/bandit/take-checkpoint.sh"]
              env:
                # Any ready replica: they are identical at equal cursors.
                - name: BANDIT_SERVER
                  value: bandit-replica:50051
                - name: CHECKPOINT_ROOT
                  value: /var/lib/bandit-checkpoints
                - name: KEEP
                  value: "24"
                # With tokens on: an admin token from a Secret mounted at /etc/bandit/tokens.
                # - name: BANDIT_TOKEN_FILE
                #   value: /etc/bandit/tokens/admin
              securityContext:
                allowPrivilegeEscalation: false
                readOnlyRootFilesystem: true
                capabilities:
                  drop: ["ALL"]
              volumeMounts:
                - name: checkpoints
                  mountPath: /var/lib/bandit-checkpoints
                - name: scripts
                  mountPath: /opt/bandit
                  readOnly: true
          volumes:
            - name: checkpoints
              persistentVolumeClaim:
                claimName: bandit-checkpoints
            - name: scripts
              configMap:
                name: bandit-checkpoint-scripts
