# videogen scales on the jobs in progress: entries of the job stream sm:queue delivered to the consumer group workers
# and not yet acknowledged (each running job calls videogen). One replica per 2 running jobs, between 1 and 4.
# minReplicaCount 1 and a long scale-down window: a new replica needs minutes to load its models.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: videogen
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: videogen
  minReplicaCount: 1
  maxReplicaCount: 4
  pollingInterval: 30
  cooldownPeriod: 900
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        scaleDown:
          stabilizationWindowSeconds: 900
  triggers:
    - type: redis-streams
      authenticationRef:
        name: redis-auth
      metadata:
        address: redis.supermimic.svc.cluster.local:6379
        stream: sm:queue
        consumerGroup: workers
        pendingEntriesCount: "2"
