# Embedded single-node Ray, started by gtr itself.
address: null
num_cpus: null          # null = all cores of this machine
include_dashboard: false
# Resources and retries of each remote task (ray.remote(**remote)) and actor (ray.remote(**actor)).
remote:
  num_cpus: 1
  max_retries: 2
actor:
  num_cpus: 1
  max_restarts: 0
# Heavy offline tasks (3DGS fit, icosphere rendering): all the cores a single node offers here.
offline:
  num_cpus: 2
  max_retries: 2
