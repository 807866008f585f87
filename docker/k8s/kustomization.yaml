# The reward server on Kubernetes (docs/DEPLOY.md, "Kubernetes"):
#   kubectl create namespace reds
#   kubectl -n reds create secret generic reds-tokens --from-file=tokens.txt   # or edit secret.yaml
#   kubectl -n reds apply -k docker/k8s/
# Set the image below (or `kustomize edit set image`) to where you pushed it.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - secret.yaml
  - pvc.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
images:
  - name: reds-server
    newName: registry.example.com/reds-server
    newTag: latest
