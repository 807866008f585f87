# Access tokens of the reward server: one caller per line, NAME SCOPE SHA256_HEX
# [TENANT] (scope score: RewardService + ModelService; admin: everything, within
# the caller's tenant; no TENANT: the default tenant; docs/SERVER.md "Tenants"). The file holds
# digests only: `reds-server --hash_token TOKEN` (or
# `podman run --rm reds-server --hash_token TOKEN`) prints one. Clients send the
# token itself ("authorization: Bearer TOKEN"; reds-client --token_file F or
# $REDS_TOKEN). The server re-reads the file when it changes, so updating the
# Secret rotates tokens without a restart (kubelet syncs it within a minute).
# Replace the placeholder below: the server refuses to start on an invalid file.
# Prefer creating it from a file kept out of git:
#   kubectl -n reds create secret generic reds-tokens --from-file=tokens.txt
apiVersion: v1
kind: Secret
metadata:
  name: reds-tokens
  labels:
    app.kubernetes.io/name: reds-server
type: Opaque
stringData:
  tokens.txt: |
    robots score REPLACE_WITH_THE_SHA256_HEX_OF_A_TOKEN
