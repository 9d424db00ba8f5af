# Join a running Ray cluster (ray start --head ...); tasks and actors run there unchanged.
address: auto
num_cpus: null
include_dashboard: false
connect_timeout_s: 10.0   # an explicit address that does not answer in this time is one error line
inline: false             # run every stage in this process, no Ray (`gtr batch` sets it inside each job)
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
