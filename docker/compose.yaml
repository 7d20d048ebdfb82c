# The paper's formation case 2 as containers: the world, one agent per robot, the recorder.
#
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit
#
# The world listens on tcp/0.0.0.0:7447 in the "world" container; everything else connects
# to it by service name. The log, the trajectory and world.json land in the "runs" volume
# (/data in each container). Not run on the development machines, which cannot run
# Docker; tests/test_docker.py checks this file's structure instead.

x-platoon: &platoon
  image: platoon:latest
  volumes:
    - runs:/data
  depends_on:
    - world

services:
  world:
    image: platoon:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
    volumes:
      - runs:/data
    expose:
      - "7447"
    command:
      - world
      - scenarios/paper-5.2-formation-case2-printed.toml
      - --listen
      - tcp/0.0.0.0:7447
      - --run
      - case2
      - --out
      - /data/case2
      - --expect-recorder
      # Containers start in any order, and the agents solve their LMIs first.
      - --startup-timeout
      - "120"

  recorder:
    <<: *platoon
    command:
      - record
      - --run
      - case2
      - -o
      - /data/case2/session.mcap
      - --connect
      - tcp/world:7447
      - --stats
      - /data/case2/recorder.json
      - --fetch-timeout
      - "120"

  agent-leader:
    <<: *platoon
    command: [agent, --robot, leader, --connect, "tcp/world:7447", --run, case2, --fetch-timeout, "120"]

  agent-f1:
    <<: *platoon
    command: [agent, --robot, f1, --connect, "tcp/world:7447", --run, case2, --fetch-timeout, "120"]

  agent-f2:
    <<: *platoon
    command: [agent, --robot, f2, --connect, "tcp/world:7447", --run, case2, --fetch-timeout, "120"]

volumes:
  runs:
