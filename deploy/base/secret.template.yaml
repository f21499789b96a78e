# TEMPLATE, not part of any kustomization: the coordinator's API keys never live in git. Create the Secret with
#   kubectl -n supermimic create secret generic supermimic-api-keys \
#     --from-literal=COORDINATOR_API_KEYS="$(openssl rand -hex 24)"
# or fill a copy of this file outside the repository and apply it. The coordinator does not start without it.
apiVersion: v1
kind: Secret
metadata:
  name: supermimic-api-keys
  namespace: supermimic
type: Opaque
stringData:
  # Comma-separated API keys that clients present to the coordinator.
  COORDINATOR_API_KEYS: ""
---
# TEMPLATE too: the internal Secret, generated (never typed, never committed) by `make deploy-secrets`:
#   kubectl -n supermimic create secret generic supermimic-internal \
#     --from-literal=SM_SERVICE_TOKEN="$(openssl rand -hex 32)" --from-literal=REDIS_PASSWORD="$(openssl rand -hex 32)"
# Every service refuses to start without SM_SERVICE_TOKEN (SM_PROFILE=deployed); Redis requires REDIS_PASSWORD.
apiVersion: v1
kind: Secret
metadata:
  name: supermimic-internal
  namespace: supermimic
type: Opaque
stringData:
  SM_SERVICE_TOKEN: ""
  REDIS_PASSWORD: ""
