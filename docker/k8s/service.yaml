apiVersion: v1
kind: Service
metadata:
  name: reward-service
  labels: {app: reward-service}
spec:
  selector: {app: reward-service}
  ports:
    - {name: http, port: 80, targetPort: http}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: reward-service-weights
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: {storage: 2Gi}
