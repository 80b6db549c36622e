# Zero to JupyterHub (z2jh) values for a course on Kubernetes: one avpviz app per student.
# helm upgrade --install avpviz jupyterhub/jupyterhub --version 4.x --values config.yaml
# Not tried here (no Kubernetes cluster): see README.md for what was and was not tested.

singleuser:
  image:
    # Built from this repository's binder/ folder with repo2docker (README.md, step 1).
    name: registry.example.org/course/avpviz
    tag: "0.1.0"
  # The student lands on the app, not on JupyterLab. Voila runs as a Jupyter Server
  # extension in the single-user server; binder/postBuild configured it from the one shipped
  # settings file, avpviz/server/config/voila.json (avpviz template,
  # output waits, avpviz.server.launch extension: TCP_NODELAY and culling of orphaned kernels).
  defaultUrl: /voila/render/app.ipynb
  cmd: jupyterhub-singleuser
  # Memory per student, from benchmarks/README.md (this machine, 2026-12-17): an app kernel
  # about 190 MB when the page opens, about 300 MB with every panel drawn, after training
  # all seven classifiers about 375 MB, the Jupyter
  # server about 100 MB; a reload starts a second kernel until the first is culled (2 min).
  memory:
    guarantee: 512M
    limit: 1G
  # Opening the page costs its kernel about 3.2 s of CPU (3.7 s more as the other panels
  # are drawn on scrolling); after that a student is idle most
  # of the time, and training all seven takes 1 CPU for about a minute.
  cpu:
    guarantee: 0.1
    limit: 1
  # No home volume: the image's home holds the pre-built Vega bundle (postBuild), and a
  # volume mounted over it would hide it; the app keeps nothing a student must save
  # (downloads go to the student's browser).
  storage:
    type: none
  # Public data download (avpviz fetch / the Data panel) needs egress to
  # raw.githubusercontent.com; everything else is served by the pod itself.
  networkPolicy:
    egressAllowRules:
      nonPrivateIPs: true

hub:
  config:
    JupyterHub:
      # Pick the school's login (OAuth, LDAP, ...). z2jh's default, the dummy
      # authenticator, lets anyone in with any name: fine for a trial, not for a class.
      authenticator_class: dummy
  # Students opening the page together: allow the whole class to start at once.
  concurrentSpawnLimit: 100
  activeServerLimit: 200

# Idle students' servers are stopped after 20 minutes (a Binder pod's is about 10).
cull:
  enabled: true
  timeout: 1200
  every: 300

scheduling:
  # Pack students onto as few nodes as possible, so idle nodes can be scaled away.
  userScheduler:
    enabled: true
  # Warm spare capacity so the first students of a lesson do not wait for a node.
  userPlaceholder:
    enabled: true
    replicas: 4

prePuller:
  # The image is pulled onto every node before the lesson, not when the first student
  # on a new node opens the page.
  hook:
    enabled: true
  continuous:
    enabled: true
