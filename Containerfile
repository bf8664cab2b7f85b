# JIF bench in a container: the harness built in release mode with MuJoCo's library beside it.
#   podman build -t jif-bench .        (or: docker build -f Containerfile -t jif-bench .)
#   podman run --rm -v $PWD/runs:/runs jif-bench sweep --preset smoke --out /runs/smoke
FROM rust:1.95-bookworm
RUN apt-get update -qq \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri python3 python3-pip \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /jif-bench
COPY . .
RUN scripts/setup && cargo build --release -p harness && cp target/release/harness /usr/local/bin/harness
# The binary's rpath is relative to target/; from /usr/local/bin it finds MuJoCo through this.
ENV LD_LIBRARY_PATH=/jif-bench/third_party/mujoco/lib \
    LP_NUM_THREADS=0
ENTRYPOINT ["harness"]
