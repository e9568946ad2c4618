# One image for every rank of a shardcast job (the server and the workers) and the client.
# Build from the repository root:
#   docker build -f deploy/docker/Dockerfile -t shardcast .
# On NVIDIA nodes run with the graphics capability so EGL finds the GPU:
#   docker run --gpus all -e NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility ...
FROM debian:bookworm

# deploy/setup.sh installs the rest from deploy/packages.txt; ssh is for mpiexec across
# containers (the Kubernetes MPIJob starts ranks over ssh).
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      ca-certificates openssh-client openssh-server \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/shardcast
COPY . .
RUN apt-get update && deploy/setup.sh && rm -rf /var/lib/apt/lists/* \
 && install -m 755 build/server/shardcast-server build/worker/shardcast-worker \
      build/client/shardcast build/gpu/cli/shardcast-render build/scene/cli/shardcast-scene \
      /usr/local/bin/ \
 && mkdir -p /scenes && shardcast-scene gen bunny --levels 4 -o /scenes/bunny_sub4.ply

EXPOSE 50051
# A single-container cluster by default: the server and 4 workers on this machine's GPU (or
# llvmpipe). TLS and a token are needed to listen beyond localhost: mount them and pass
# --listen 0.0.0.0:50051 --tls-cert ... --tls-key ... --token-file ... instead.
# The failover launch (README, "What survives failures"): a hydra proxy a rank, so one worker's
# death is not the container's.
CMD ["mpiexec", "-launcher", "fork", "-disable-auto-cleanup", \
     "-hosts", "rank0,rank1,rank2,rank3,rank4", \
     "-n", "1", "shardcast-server", "--scene-root", "/scenes", "--scene", \
     "bunny_sub4.ply", ":", "-n", "4", "shardcast-worker"]
