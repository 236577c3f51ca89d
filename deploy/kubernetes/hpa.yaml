# The service keeps no state between requests, so it scales by replicas: add them when the
# solver workers' CPU runs hot (each replica requests one core per worker, deployment.yaml),
# remove them slowly so a burst of replans does not flap.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cmd-planner
  labels:
    app.kubernetes.io/name: cmd-planner
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cmd-planner
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
