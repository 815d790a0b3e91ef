# kubectl apply -k deploy/k8s   (kustomize; plain `kubectl apply -f` would choke on this file)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
images:
  - name: lipsync
    newTag: 0.1.0
