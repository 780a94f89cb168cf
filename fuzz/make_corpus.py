#!/usr/bin/python3
"""Writes the seed corpora fuzz/corpus/<target>/ (a few valid inputs per target, from the
formats' documentation and the unit tests' examples in tests/), in each fuzz target's input
layout (see the comment at the top of each *_fuzzer.cc).

Run with Debian's /usr/bin/python3 (python3-protobuf) from anywhere; needs protoc on PATH.
The files are committed; rerun only when a format or an input layout changes.
"""
import os
import struct
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CORPUS = os.path.join(HERE, "corpus")


def load_proto():
    out = tempfile.mkdtemp(prefix="fuzz_corpus_pb_")
    subprocess.check_call(["protoc", "--proto_path=" + os.path.join(ROOT, "proto"),
                           "--python_out=" + out, "bandit/v1/bandit.proto"])
    sys.path.insert(0, out)
    from bandit.v1 import bandit_pb2  # noqa: E402
    return bandit_pb2


pb = load_proto()


def write(target, name, data):
    d = os.path.join(CORPUS, target + "_fuzzer")
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def posterior(dim, lam=1.0, half_life=0.0, obs=(), version=2):
    """bandit::Posterior::Encode (bandit/posterior.cc) of a posterior that saw `obs` [(x, r)]."""
    s = [[0.0] * dim for _ in range(dim)]
    b = [0.0] * dim
    ws = rs = rss = 0.0
    for x, r in obs:
        for i in range(dim):
            b[i] += r * x[i]
            for j in range(dim):
                s[i][j] += x[i] * x[j]
        ws += 1
        rs += r
        rss += r * r
    out = struct.pack("<BIddd", version, dim, lam, half_life, 0.0)
    if version >= 2:
        out += struct.pack("<d", 0.0)
    out += struct.pack("<qddd", len(obs), ws, rs, rss)
    for i in range(dim):
        for j in range(i, dim):
            out += struct.pack("<d", s[i][j])
    out += struct.pack("<%dd" % dim, *b)
    return out


def spec(name="m", policy=pb.LINUCB, context_dim=2, arm_feature_dim=0, **kw):
    s = pb.ModelSpec(name=name, policy=policy, context_dim=context_dim,
                     arm_feature_dim=arm_feature_dim, **kw)
    s.reward_window.seconds = 60
    return s


def features(dense=(), named=None):
    f = pb.Features(dense=list(dense))
    for k, v in (named or {}).items():
        f.named[k] = v
    return f


def choose(model="m", ctx=(0.5, 1.0), arms=("a", "b"), event_id="", arm_feats=None, **kw):
    req = pb.ChooseRequest(model=model, context=features(ctx), event_id=event_id, **kw)
    for i, a in enumerate(arms):
        c = req.candidates.add(arm_id=a)
        if arm_feats is not None:
            c.features.CopyFrom(features(arm_feats[i]))
    return req


# --- posterior: [u8 ops][f64 time][f64 reward] + encoding ---
prefix = struct.pack("<Bdd", 0x0F, 10.0, 1.0)
write("posterior", "prior_d1", prefix + posterior(1))
write("posterior", "prior_d3_v1", prefix + posterior(3, version=1))
write("posterior", "learned_d3", prefix + posterior(3, lam=0.5, obs=[([1, 0.2, 1], 1), ([1, 1, 0], 0)]))
write("posterior", "forgetting_d2", prefix + posterior(2, half_life=3600.0, obs=[([1, 2], 0.5)]))

# --- request_validation: [u8 tag][u8 dim] + request ---
def rv(tag, dim, msg):
    return bytes([tag, dim]) + msg.SerializeToString()

snap = pb.ModelSnapshot(format_version=1, spec=spec(context_dim=2))
snap.arms.add(arm_id="a", posterior=posterior(3, obs=[([1, 0.5, 1], 1)]))
snap.arms.add(arm_id="b", posterior=posterior(3))
write("request_validation", "create_linucb", rv(0, 2, pb.CreateModelRequest(spec=spec())))
write("request_validation", "create_every_field", rv(0, 2, pb.CreateModelRequest(spec=spec(
    policy=pb.SOFTMAX, arm_feature_dim=1, bias=False, alpha=0.5, ts_scale=2, ridge_lambda=3,
    exploration_floor=0.1, default_reward=0.5, reward_min=-1, reward_max=2, max_candidates=10,
    seed=7, epsilon=0.2, epsilon_decay=50, ucb_c=1, temperature=0.3, optimistic_value=1,
    optimistic_count=2, imputation=pb.IMPUTE_PREDICTED_MEAN, late_rewards=pb.LEARN_LATE))))
forget = spec(policy=pb.LINEAR_TS)
forget.forgetting_half_life.seconds = 86400
write("request_validation", "update_forgetting", rv(1, 2, pb.UpdateModelRequest(spec=forget)))
write("request_validation", "get_model", rv(2, 0, pb.GetModelRequest(name="ads")))
write("request_validation", "delete_model", rv(3, 0, pb.DeleteModelRequest(name="ads")))
write("request_validation", "choose_dense", rv(4, 2, choose(event_id="e1", top_n=1)))
named = pb.ChooseRequest(model="m", context=features(named={"age": 1.0, "tier=gold": 1.0}))
named.candidates.add(arm_id="x", features=features([0.25]))
write("request_validation", "choose_named", rv(4, 3, named))
write("request_validation", "reward", rv(5, 0, pb.RewardRequest(event_id="e1", reward=1, model="m")))
write("request_validation", "activate", rv(6, 0, pb.ActivateRequest(event_id="e1")))
write("request_validation", "get_regret", rv(7, 0, pb.GetRegretRequest(model="m")))
write("request_validation", "get_arm", rv(8, 2, pb.GetArmRequest(model="m", arm_id="a",
                                                                 context=features([1, 2]))))
write("request_validation", "export", rv(9, 0, pb.ExportDecisionsRequest(model="m")))
write("request_validation", "import", rv(10, 2, pb.ImportModelRequest(snapshot=snap, create=True)))

# --- model_snapshot: the file ---
write("model_snapshot", "two_arms", snap.SerializeToString())
snap2 = pb.ModelSnapshot(format_version=1, spec=forget)
snap2.arms.add(arm_id="x", posterior=posterior(3, half_life=86400.0, obs=[([1, 1, 1], 0.5)]))
write("model_snapshot", "forgetting", snap2.SerializeToString())
snap3 = pb.ModelSnapshot(format_version=1, spec=spec(name="feat", context_dim=1, arm_feature_dim=2,
                                                    bias=False))
write("model_snapshot", "no_arms", snap3.SerializeToString())

# --- core: records [u8 tag][u16 len][message]; tag 13 = advance the clock by len seconds ---
def rec(tag, msg=None, length=None):
    data = b"" if msg is None else msg.SerializeToString()
    n = len(data) if length is None else length
    return struct.pack("<BH", tag, n) + data

write("core", "choose_reward", rec(5, choose(event_id="e1")) +
      rec(6, pb.RewardRequest(event_id="e1", reward=1, model="m")) + rec(12, pb.DrainRequest()) +
      rec(9, pb.GetArmRequest(model="m", arm_id="a", context=features([0.5, 1]))) +
      rec(8, pb.GetRegretRequest(model="m")))
write("core", "expire_late_reward",
      rec(5, choose(model="t", event_id="e2", arms=("a", "b", "c"),
                    arm_feats=([1], [0], [0.5]))) +
      rec(13, None, 120) + rec(6, pb.RewardRequest(event_id="e2", reward=1)) +
      rec(10, pb.ExportDecisionsRequest(model="t")))
write("core", "deferred_activate",
      rec(5, choose(event_id="e3", defer_learning=True)) +
      rec(7, pb.ActivateRequest(event_id="e3", model="m")) + rec(13, None, 61) +
      rec(10, pb.ExportDecisionsRequest()))
write("core", "admin",
      rec(0, pb.CreateModelRequest(spec=spec(name="u", policy=pb.UCB1, context_dim=0))) +
      rec(5, choose(model="u", ctx=())) +
      rec(3, pb.UpdateModelRequest(spec=spec(name="u", policy=pb.BETA_TS, context_dim=0))) +
      rec(1, pb.GetModelRequest(name="u")) + rec(2, pb.ListModelsRequest()) +
      rec(4, pb.DeleteModelRequest(name="u")))
write("core", "import_choose", rec(11, pb.ImportModelRequest(snapshot=snap, create=True)) +
      rec(5, choose()) + rec(9, pb.GetArmRequest(model="m", arm_id="a")))
write("core", "named_features", rec(5, named))

# --- readers: the unit tests' rows (tests/replay/readers_test.cc) ---
OBD_HEADER = (",timestamp,item_id,position,click,propensity_score,user_feature_0,user_feature_1,"
              "user-item_affinity_0,user-item_affinity_1,user-item_affinity_2\n")
ITEMS = ",item_id,item_feature_0,item_feature_1\n0,0,-0.5,aaa\n1,1,0.25,bbb\n2,2,1.5,aaa\n"
ROW1 = "0,2019-11-24 00:01:03.979311+00:00,2,1,1,0.05,u0a,u1b,0.0,3.0,0.0\n"
ROW2 = "1,2019-11-24 00:02:00+00:00,0,3,0,1e-06,u0b,u1b,1.0,0.0,0.0\n"
write("obd_reader", "with_items", b"\x02\x48" + (ITEMS + "\0" + OBD_HEADER + ROW1 + ROW2).encode())
write("obd_reader", "num_items_skip_bad", bytes([0x33, 0x08]) +
      (OBD_HEADER + ROW1 + "0,yesterday,2,1,1,0.05,u0a,u1b,0.0,3.0,0.0\n" + ROW2).encode())
write("obd_reader", "position_filter", bytes([0x0E, 0x24]) + (ITEMS + "\0" + OBD_HEADER + ROW1 +
                                                             ROW2).encode())

DSJSON = ('{"_label_cost":-1,"_label_probability":0.8,"_label_Action":2,"_labelIndex":1,'
          '"Timestamp":"2019-11-24T00:01:03.5Z","EventId":"e1","a":[2,1,3],"p":[0.8,0.1,0.1],'
          '"c":{"User":{"age":25,"tier":"gold","vip":true},"_multi":[{"I":{"id":"x"}},{"I":{"id":"y"}},'
          '{"I":{"id":"z","price":[1.5,2]}}]}}')
write("dsjson_reader", "good", b"\x46" + (DSJSON + "\n\n").encode())
write("dsjson_reader", "no_multi_skip_bad", b"\x07" + (
    '{"_label_cost":0,"_label_probability":0.5,"_labelIndex":0,"a":[1,2],"c":{"x":1}}\n'
    '{"_label_cost":-1,}\n' + DSJSON + "\n").encode())

CAMEL = ('{"model":"m","eventId":"e1","decisionTime":"2024-01-02T03:04:05.250Z","context":[1,2.5],'
         '"candidateArms":["a","b"],"armFeatures":[0.1,0.2,0.3,0.4],"chosenIndex":1,"chosenArm":"b",'
         '"propensity":0.25,"policy":"LINUCB","modelVersion":"3","reward":1,"outcome":"REWARDED"}')
SNAKE = ('{"model":"m","event_id":"e2","context":[0,"1.5"],"candidate_arms":["a","b"],'
         '"arm_features":[1,2,3,4],"propensity":"0.5"}')
write("decision_log_reader", "camel_and_snake", b"\x00" + (CAMEL + "\n" + SNAKE + "\n").encode())
write("decision_log_reader", "filter_dropped", b"\x03" + (
    CAMEL.replace('"m"', '"other"', 1) + "\n" + SNAKE.replace("}", ',"outcome":"DROPPED"}') + "\n" +
    CAMEL + "\n").encode())

# --- line_reader: the file ---
write("line_reader", "crlf_csv", OBD_HEADER.replace("\n", "\r\n") + ROW1.replace("\n", "\r\n") +
      "0,2019-11-24T00:01:03Z,-12,+1.5e3\r")
write("line_reader", "timestamps", "2019-11-24 00:01:03.979311+00:00,2024-01-02T03:04:05-05:30\n"
      "\n\n1970-01-01 00:00:00Z,9999-12-31 23:59:60.5\nlast")
print("wrote", CORPUS)
