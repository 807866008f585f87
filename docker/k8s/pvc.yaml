# The shared model repository: <model>/<version>/ artefact folders and
# labels.json (docs/SERVER.md, "Model repository"). Every scoring replica
# mounts it read-only (deployment.yaml) and polls it every --poll_interval, so
# a version published into it (written elsewhere, renamed in) reaches every
# replica within seconds, and labels.json changes (stable / canary) too.
#
# ReadWriteMany (NFS, CephFS, EFS, Filestore, Azure Files) so that one writer
# can publish into it (a CI job, a `reds train` Job, or a single admin server
# with --data_root: docs/DEPLOY.md); the scoring pods still mount it readOnly.
# A ReadOnlyMany claim works too when the volume is pre-populated (a static PV
# or a snapshot): change accessModes and nothing else.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: reds-models
  labels:
    app.kubernetes.io/name: reds-server
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 10Gi
  # storageClassName: nfs-client
