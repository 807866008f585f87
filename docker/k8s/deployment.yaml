# The scoring replicas of the reward server. Each replica is independent:
# the models come from the shared read-only repository (pvc.yaml), sessions
# live in the replica that opened them. A Score stream is one HTTP/2 stream,
# so it stays on one replica for its whole episode; ScoreEpisode,
# InferSubtask and the model listing go to any replica.
#
# The lifecycle services (datasets, Train / Relabel jobs, labels, canaries)
# are off here (--data_root= and a read-only repository): an upload that
# landed on one replica would be invisible to the others. Run them on one
# admin instance instead (docs/DEPLOY.md, "Kubernetes").
apiVersion: apps/v1
kind: Deployment
metadata:
  name: reds-server
  labels:
    app.kubernetes.io/name: reds-server
    app.kubernetes.io/component: scoring
spec:
  replicas: 2   # the HorizontalPodAutoscaler (hpa.yaml) takes over from here
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: reds-server
      app.kubernetes.io/component: scoring
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: reds-server
        app.kubernetes.io/component: scoring
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # The server's own grace (--grace_period, 10 s) for open Score streams,
      # plus the preStop pause, plus a margin.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: reds-server
                    app.kubernetes.io/component: scoring
      containers:
        - name: reds-server
          image: reds-server
          imagePullPolicy: IfNotPresent
          # The image's entrypoint sets --repository=/models --data_root=/data
          # --address=0.0.0.0:50051 --metrics_address=0.0.0.0:9464; these
          # replace its default command. --score_threads matches the CPU
          # request (the process sees every core of the node otherwise).
          args:
            - --tokens=/etc/reds/tokens/tokens.txt
            - --data_root=
            - --score_threads=2
            - --grace_period=10s
          env:
            - name: OMP_NUM_THREADS
              value: "2"
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          # Native gRPC probes (Kubernetes >= 1.24; GA in 1.27) on
          # grpc.health.v1 service "": SERVING once the first round of model
          # loads finished, NOT_SERVING while draining after SIGTERM. They
          # speak plaintext: with --tls_cert in the pod, use an exec probe
          # (reds-client health --tls_ca ...) instead (docs/DEPLOY.md).
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 60   # up to 5 minutes to load and warm the models
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          lifecycle:
            preStop:
              # Let the endpoints controller take the pod out of the Services
              # before the server starts refusing new streams.
              exec:
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 6Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: models
              mountPath: /models
              readOnly: true
            - name: tokens
              mountPath: /etc/reds/tokens
              readOnly: true
            - name: data
              mountPath: /data
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: models
          persistentVolumeClaim:
            claimName: reds-models
            readOnly: true
        - name: tokens
          secret:
            secretName: reds-tokens
            defaultMode: 0440
        - name: data
          emptyDir:
            sizeLimit: 1Gi
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
