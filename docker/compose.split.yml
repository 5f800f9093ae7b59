# Override for a deployment split across two hosts (see README, "Running with Docker Compose"):
#
#   host A (proxy and leader):
#     docker-compose -f docker-compose.yml -f docker/compose.split.yml up netem leader
#   host B (follower), HOST_A being host A's address:
#     TELEOP_CONNECT=tcp/HOST_A:7447 docker-compose -f docker-compose.yml -f docker/compose.split.yml up --no-deps follower
#
# The proxy's router port is published on host A (TELEOP_PORT, default 7447); the follower's
# network gets a route out so that host B's follower reaches it. The leader's network stays
# internal: on host A only the proxy can reach the leader, and the proxy is the only thing host B
# can reach, so every state still crosses the impairment.
services:
  netem:
    ports:
      - "${TELEOP_PORT:-7447}:7447"

networks:
  follower_net:
    internal: false
