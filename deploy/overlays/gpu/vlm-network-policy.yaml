# vLLM serves the planner only (the base denies every other ingress).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: vlm-from-planner
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: vlm
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: planner
      ports:
        - {protocol: TCP, port: 8000}
