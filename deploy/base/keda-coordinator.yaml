# The coordinator scales on the lag of its work queue: entries of the Redis stream sm:queue (COORDINATOR_KEY_PREFIX + ":queue") not yet
# delivered to the consumer group workers. One replica per 5 waiting jobs, between 1 and 8.
# KEDA's operator runs in its own namespace, hence the fully qualified redis address.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: coordinator
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: coordinator
  minReplicaCount: 1
  maxReplicaCount: 8
  pollingInterval: 15
  cooldownPeriod: 300
  triggers:
    - type: redis-streams
      authenticationRef:
        name: redis-auth
      metadata:
        address: redis.supermimic.svc.cluster.local:6379
        stream: sm:queue
        consumerGroup: workers
        lagCount: "5"
---
# Redis wants its password (supermimic-internal); every redis-streams trigger authenticates through this.
apiVersion: keda.sh/v1alpha1
kind: TriggerAuthentication
metadata:
  name: redis-auth
spec:
  secretTargetRef:
    - parameter: password
      name: supermimic-internal
      key: REDIS_PASSWORD
