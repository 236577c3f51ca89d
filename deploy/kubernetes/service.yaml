# Any load balancer works in front: the service keeps no state between requests.
apiVersion: v1
kind: Service
metadata:
  name: cmd-planner
  labels:
    app.kubernetes.io/name: cmd-planner
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: cmd-planner
  ports:
    - name: http
      port: 80
      targetPort: http
