defaults:
  - base

kind: ray
# Join a running cluster instead of starting a local 2-CPU Ray (README, "Running on a Ray cluster"):
#   collector.ray_address=auto (or host:port)  collector.num_workers=8
#   collector.ray_num_cpus=1  collector.ray_num_gpus=0   (reserved per collector worker)
#   collector.ray_start_timeout_s=300   (seconds the actors have to start, at the start and after a
#                                        restart; past it the run stops with its checkpoint)
