#!/bin/sh
# A launcher for MPICH's hydra whose hosts are network namespaces of this machine (the
# multi-host test, tests/cluster/multi_host_test.cpp): `mpiexec -launcher ssh -launcher-exec
# THIS` calls it as it would call ssh, THIS [ssh options] HOST COMMAND..., and it runs COMMAND
# in the namespace named HOST instead. Where SHARDCAST_NETNS_LOG is set, HOST is added to it.
while [ "${1#-}" != "$1" ]; do shift; done
host=$1
shift
if [ -n "$SHARDCAST_NETNS_LOG" ]; then echo "$host" >>"$SHARDCAST_NETNS_LOG"; fi
exec ip netns exec "$host" sh -c "$*"
