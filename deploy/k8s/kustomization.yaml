# kubectl apply -k deploy/k8s   (namespace-less: add `namespace:` here or pass -n)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - service.yaml
  - statefulset.yaml
# Pin the image without editing statefulset.yaml:
# images:
#   - name: bandit-server
#     newName: registry.example.com/bandit-server
#     newTag: "1.0.0"
