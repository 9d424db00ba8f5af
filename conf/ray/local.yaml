# Embedded single-node Ray, started by gtr itself.
address: null
num_cpus: null          # null = all cores of this machine
include_dashboard: false
# Resources and retries of each remote task/actor (ray.remote(**remote)).
remote:
  num_cpus: 1
  max_retries: 2
