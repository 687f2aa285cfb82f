# The resume key: every replica seals and checks resume tokens with it (HMAC-SHA256), so all of
# them must share it for a resumable episode to move between pods. deployment.yaml mounts it
# read-only at /etc/diar/resume/key (DIAR_RESUME_KEY_FILE); see docs/operations.md#enabling.
#
# This file only holds a PLACEHOLDER, shorter than the 32 bytes diar-server requires, so a pod
# that gets it refuses to start instead of running with a key published here. Create the real
# Secret instead of applying this file:
#   openssl rand -hex 32 > resume.key            # once; keep it in your secret store
#   kubectl create secret generic diar-resume-key --from-file=key=resume.key
#   kubectl apply -f deploy/k8s/ -l 'app.kubernetes.io/component!=resume-key-placeholder'
# Applying this file over the real Secret puts the placeholder back: running pods keep the key
# they read at start-up, new ones refuse to start. Changing the key: docs/operations.md#key-rotation.
apiVersion: v1
kind: Secret
metadata:
  name: diar-resume-key
  labels:
    app.kubernetes.io/name: diar-server
    app.kubernetes.io/component: resume-key-placeholder
type: Opaque
stringData:
  key: REPLACE-ME
