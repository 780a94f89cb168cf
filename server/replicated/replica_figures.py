#!/usr/bin/python3
"""Figures of bandit-server on the JetStream log (server/replicated/README.md, "Measured").

Starts a 3-node nats-server cluster on free loopback ports and bandit-server replicas on it
(fresh temporary directories), and measures through gRPC:
  - applier + learner throughput of one replica on a backlog (catch-up of an empty replica):
    stream records/s and local events/s;
  - convergence time of a replica SIGKILLed while the others went on, from its restart to
    "caught up" (Drain);
  - Choose / Reward latency and throughput through the replicas while traffic runs (client
    side, one call in flight per thread): with both replicas up, and with one of them down;
    then the same traffic against one server on the embedded log, in the same run;
  - each replica's own catch-up report ("caught up with stream ...": records, seconds,
    records/s from Replica::Start, i.e. after RocksDB opened and the local tail was learned).
The load average (os.getloadavg) is printed at the start and the end: the machine is shared.

Usage: /usr/bin/python3 server/replicated/replica_figures.py BUILD_DIR [--decisions=N]
(Debian's python3-grpcio; the stubs come from BUILD_DIR/client/python/gen, target python_client).
"""
import argparse
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def nats_cluster(root, binary):
    ports = [(free_port(), free_port(), free_port()) for _ in range(3)]
    routes = ",".join(f"nats://127.0.0.1:{c}" for _, c, _ in ports)
    procs = []
    for i, (client, cluster, monitor) in enumerate(ports):
        conf = os.path.join(root, f"n{i}.conf")
        with open(conf, "w") as f:
            f.write(f"""server_name: n{i}
listen: 127.0.0.1:{client}
http: 127.0.0.1:{monitor}
jetstream {{ store_dir: "{root}/n{i}" }}
cluster {{ name: figures, listen: 127.0.0.1:{cluster}, routes: [{routes}] }}
""")
        log = open(os.path.join(root, f"n{i}.log"), "w")
        procs.append(subprocess.Popen([binary, "-c", conf], stdout=log, stderr=log))
    return procs, [f"nats://127.0.0.1:{c}" for c, _, _ in ports]


class Replica:
    def __init__(self, build, root, name, urls, stream):
        self.build, self.dir, self.urls, self.stream = build, os.path.join(root, name), urls, stream
        os.makedirs(self.dir, exist_ok=True)
        self.proc = None

    def start(self):
        port_file = os.path.join(self.dir, "port")
        if os.path.exists(port_file):
            os.remove(port_file)
        log = open(os.path.join(self.dir, "server.log"), "a")
        self.proc = subprocess.Popen(
            [os.path.join(self.build, "server/bandit-server"), f"--data_dir={self.dir}/data",
             "--port=0", f"--port_file={port_file}"] +
            (["--nats_urls=" + ",".join(self.urls), f"--replicated_stream={self.stream}"]
             if self.urls else []), stdout=log, stderr=log)
        for _ in range(600):
            if os.path.exists(port_file):
                break
            if self.proc.poll() is not None:
                sys.exit(f"bandit-server exited; see {self.dir}/server.log")
            time.sleep(0.05)
        self.address = open(port_file).read().strip()
        self.channel = grpc.insecure_channel(self.address)
        grpc.channel_ready_future(self.channel).result(timeout=30)
        self.stub = pb_grpc.BanditServiceStub(self.channel)

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait()

    def caught_up_line(self):
        """The replica's last "caught up with stream ..." log line (Replica), or ""."""
        try:
            lines = open(os.path.join(self.dir, "server.log")).read().splitlines()
        except OSError:
            return ""
        found = [l for l in lines if "caught up with stream" in l]
        return found[-1].split("replica: ", 1)[-1] if found else ""

    def catch_up(self):
        """Drain until caught up; returns the last DrainResponse."""
        for _ in range(100000):
            r = self.stub.Drain(pb.DrainRequest(max_wait={"seconds": 1}), timeout=30)
            if r.caught_up:
                return r
        raise RuntimeError("never caught up")


def spec(window_s):
    return pb.ModelSpec(name="fig", policy=pb.LINUCB, context_dim=8, seed=3,
                        reward_window={"seconds": window_s}, default_reward=0.0)


def traffic(replicas, n, threads, prefix, lat):
    """n decisions over `threads` threads, each through a random replica; 30% rewarded
    through another replica. Appends (kind, seconds) to lat."""
    def worker(t):
        rng = random.Random(t)
        for i in range(t, n, threads):
            at = rng.randrange(len(replicas))
            req = pb.ChooseRequest(model="fig", event_id=f"{prefix}-{i}")
            req.context.dense.extend(rng.gauss(0, 1) for _ in range(8))
            for a in range(20):
                req.candidates.add(arm_id=f"arm-{a}")
            t0 = time.perf_counter()
            replicas[at].stub.Choose(req, timeout=30)
            lat.append(("choose", time.perf_counter() - t0))
            if rng.random() < 0.3:
                by = replicas[(at + 1) % len(replicas)]
                t0 = time.perf_counter()
                by.stub.Reward(pb.RewardRequest(event_id=f"{prefix}-{i}", reward=rng.random()),
                               timeout=30)
                lat.append(("reward", time.perf_counter() - t0))
    ts = [threading.Thread(target=worker, args=(t,)) for t in range(threads)]
    t0 = time.perf_counter()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return time.perf_counter() - t0


def quantile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def summary(name, xs, secs, decisions):
    c = [v for k, v in xs if k == "choose"]
    w = [v for k, v in xs if k == "reward"]
    return (f"{name}: {len(xs) / secs:.0f} calls/s ({decisions / secs:.0f} decisions/s, "
            f"{len(w)} rewards); Choose p50 {quantile(c, .5) * 1e3:.2f} p99 "
            f"{quantile(c, .99) * 1e3:.2f} ms; Reward p50 {quantile(w, .5) * 1e3:.2f} p99 "
            f"{quantile(w, .99) * 1e3:.2f} ms")


def load():
    return "load average %.1f %.1f %.1f" % os.getloadavg()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--decisions", type=int, default=3000)
    ap.add_argument("--threads", type=int, default=4)
    args = ap.parse_args()
    sys.path.insert(0, os.path.join(args.build, "client/python/gen"))
    global grpc, pb, pb_grpc
    import grpc
    from bandit.v1 import bandit_pb2 as pb, bandit_pb2_grpc as pb_grpc

    print(f"start: {time.strftime('%Y-%m-%d %H:%M:%S')}, {load()}", flush=True)
    root = tempfile.mkdtemp(prefix="replica_figures-")
    nats, urls = nats_cluster(root, shutil.which("nats-server") or "/usr/sbin/nats-server")
    reps = []
    try:
        stream = "FIGURES"
        reps = [Replica(args.build, root, f"r{i}", urls, stream) for i in range(3)]
        for r in reps[:2]:
            r.start()
        reps[0].stub.CreateModel(pb.CreateModelRequest(spec=spec(3600)), timeout=60)
        for r in reps[:2]:
            r.catch_up()
        lat, lat1 = [], []
        n = args.decisions
        secs = traffic(reps[:2], n // 2, args.threads, "a", lat)
        # A replica is SIGKILLed; the other goes on; time its convergence after the restart.
        reps[1].kill()
        secs1 = traffic(reps[:1], n // 2, args.threads, "b", lat1)
        reps[0].catch_up()
        t0 = time.perf_counter()
        reps[1].start()
        reps[1].catch_up()
        converge = time.perf_counter() - t0
        # An empty replica reads the whole stream: applier + learner on a backlog.
        last = reps[0].catch_up()
        t0 = time.perf_counter()
        reps[2].start()
        started = time.perf_counter() - t0
        d = reps[2].catch_up()
        catch = time.perf_counter() - t0
        records = None
        try:
            import json
            import urllib.request
            # The stream's length from a node's monitoring endpoint.
            conf = open(os.path.join(root, "n0.conf")).read()
            mon = conf.split("http: ")[1].split("\n")[0]
            jsz = json.load(urllib.request.urlopen(f"http://{mon}/jsz?streams=true"))
            records = jsz.get("messages")
        except Exception:
            pass
        # The same traffic against one server on the embedded log, in the same run.
        emb = Replica(args.build, root, "embedded", None, None)
        reps.append(emb)
        emb.start()
        emb.stub.CreateModel(pb.CreateModelRequest(spec=spec(3600)), timeout=60)
        elat = []
        esecs = traffic([emb], n, args.threads, "e", elat)
        print(f"decisions={n} threads={args.threads}, 3 nats-server (R=3); K=20, d=8; 30% of "
              "decisions rewarded (through the other replica when two are up)")
        print(summary("JetStream log, 2 replicas up", lat, secs, n // 2))
        print(summary("JetStream log, 1 replica (the other SIGKILLed)", lat1, secs1, n // 2))
        print(summary("embedded log, 1 server", elat, esecs, n))
        print(f"restart of a SIGKILLed replica ({n // 2} decisions behind): caught up {converge:.2f} s"
              " after its start (process start and RocksDB recovery included); its report: "
              f"{reps[1].caught_up_line()}")
        print(f"empty replica: serving after {started:.2f} s, applier + learner caught up after "
              f"{catch:.2f} s (process start included); stream records {records}, local events "
              f"{d.applied}: {(records or 0) / catch:.0f} records/s, {d.applied / catch:.0f} "
              f"events/s; its report: {reps[2].caught_up_line()}")
        print(f"end: {time.strftime('%Y-%m-%d %H:%M:%S')}, {load()}")
    finally:
        for r in reps:
            if r.proc is not None and r.proc.poll() is None:
                r.kill()
        for p in nats:
            p.kill()
            p.wait()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
