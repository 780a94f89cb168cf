# kubectl apply -k deploy/k8s/replicated -n bandit   (namespace-less, like deploy/k8s)
# The replicated configuration: a 3-node NATS JetStream cluster (nats.yaml), bandit-server
# replicas on it (bandit-replicas.yaml), and the checkpoint volume + CronJob that seed new
# replicas (checkpoints.yaml). deploy/README.md, "Replicated".
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - nats.yaml
  - bandit-replicas.yaml
  - checkpoints.yaml
# The two scripts, shared with deploy/compose/replicated.yaml, as one ConfigMap.
configMapGenerator:
  - name: bandit-checkpoint-scripts
    files:
      - seed-from-checkpoint.sh
      - take-checkpoint.sh
    options:
      labels:
        app.kubernetes.io/name: bandit-replica
# Pin one image for the server, its init container and the CronJob (the same build everywhere):
# images:
#   - name: bandit-server
#     newName: registry.example.com/bandit-server
#     digest: sha256:...
