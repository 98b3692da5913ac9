# kubectl apply -k docker/k8s   (README.md)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service-rest.yaml
  - service-grpc.yaml
  - service-grpc-headless.yaml
  - pdb.yaml
  - hpa.yaml
# For a real cluster, point the image at the registry it was pushed to (README.md, "Getting the image to a cluster"):
# images:
#   - name: pedcast
#     newName: registry.example.com/team/pedcast
#     newTag: "0.1.0"
