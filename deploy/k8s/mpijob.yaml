# shardcast on Kubernetes with the Kubeflow MPI Operator (v2beta1, MPICH): the launcher pod is
# rank 0 (the gRPC server, runLauncherAsWorker), the worker pods hold one GPU each and run one
# shardcast-worker rank. Clients reach the server through the Service below, with TLS and a
# bearer token (a Secret "shardcast-tls" with tls.crt/tls.key and "shardcast-token" with token).
#   docker build -f deploy/docker/Dockerfile -t REGISTRY/shardcast:latest . && docker push ...
#   kubectl apply -f deploy/k8s/mpijob.yaml
#   shardcast --server shardcast.NAMESPACE.svc:50051 --tls-ca ca.pem --token-file token status
# Failures: a worker pod's rank that dies or stalls is dropped and the server goes on with the
# others (mpiexec -disable-auto-cleanup); when the server itself dies the workers exit within
# their silence limit, mpiexec fails, and the launcher restarts the whole job (restartPolicy
# OnFailure, up to backoffLimit times): clients reconnect by themselves.
apiVersion: kubeflow.org/v2beta1
kind: MPIJob
metadata:
  name: shardcast
spec:
  slotsPerWorker: 1
  runLauncherAsWorker: true
  mpiImplementation: MPICH
  sshAuthMountPath: /root/.ssh
  runPolicy:
    cleanPodPolicy: Running
    backoffLimit: 20
  mpiReplicaSpecs:
    Launcher:
      replicas: 1
      template:
        metadata:
          labels:
            app: shardcast-server
        spec:
          restartPolicy: OnFailure
          containers:
            - name: server
              image: REGISTRY/shardcast:latest
              command:
                - mpiexec
                - -disable-auto-cleanup
                - -n
                - "1"
                - shardcast-server
                - --listen
                - 0.0.0.0:50051
                - --tls-cert
                - /tls/tls.crt
                - --tls-key
                - /tls/tls.key
                - --token-file
                - /token/token
                - --scene-root
                - /scenes
                - --scene
                - bunny_sub4.ply
                - ":"
                - -n
                - "4"
                - shardcast-worker
              ports:
                - containerPort: 50051
              readinessProbe:
                grpc:
                  port: 50051
                periodSeconds: 5
              volumeMounts:
                - { name: tls, mountPath: /tls, readOnly: true }
                - { name: token, mountPath: /token, readOnly: true }
          volumes:
            - name: tls
              secret: { secretName: shardcast-tls }
            - name: token
              secret: { secretName: shardcast-token }
    Worker:
      replicas: 4
      template:
        spec:
          containers:
            - name: worker
              image: REGISTRY/shardcast:latest
              env:
                # EGL on the GPU needs the driver's graphics libraries in the container.
                - name: NVIDIA_DRIVER_CAPABILITIES
                  value: graphics,compute,utility
              resources:
                limits:
                  nvidia.com/gpu: 1
---
apiVersion: v1
kind: Service
metadata:
  name: shardcast
spec:
  selector:
    app: shardcast-server
  ports:
    - name: grpc
      port: 50051
      targetPort: 50051
