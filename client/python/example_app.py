#!/usr/bin/python3
"""Example application: an ad slot served by bandit-server.

Creates a LinUCB model (or reuses it), then for a few simulated page views asks which ad to show
and reports a click when the simulated user clicks, and prints the server's regret estimate.

  PYTHONPATH=build/client/python/gen:client/python \\
    /usr/bin/python3 client/python/example_app.py --target=127.0.0.1:50051
"""

import argparse
import random
import sys
import uuid

import grpc

from bandit_client import BanditClient, BanditError

ADS = ["ad_sports", "ad_travel", "ad_books"]


def click_probability(user, ad):
    # The simulated truth: sports fans click sports ads, travellers travel ads.
    sporty, traveller = user
    return {"ad_sports": 0.1 + 0.6 * sporty, "ad_travel": 0.1 + 0.6 * traveller,
            "ad_books": 0.2}[ad]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", default="127.0.0.1:50051")
    p.add_argument("--model", default="example_ads")
    p.add_argument("--views", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)

    rng = random.Random(args.seed)
    with BanditClient(args.target, deadline_s=5.0) as client:
        try:
            client.create_model(args.model, context_dim=2, policy="linucb", alpha=1.0,
                                reward_window_s=60, seed=args.seed)
            print(f"created model {args.model}")
        except BanditError as e:
            if e.code != grpc.StatusCode.ALREADY_EXISTS:
                raise
            print(f"model {args.model} exists; reusing it")

        clicks = 0
        for _ in range(args.views):
            user = (rng.random(), rng.random())
            # A client-given event id makes choose safe to retry (the server refuses a second
            # decision with the same id).
            decision = client.choose(args.model, context=list(user), arms=ADS,
                                     event_id=f"view-{uuid.uuid4()}")
            if rng.random() < click_probability(user, decision.arm_id):
                client.reward(decision.event_id, 1.0, model=args.model)
                clicks += 1
            # A non-click needs no call: the decision is learned with the default reward (0)
            # when its reward window ends.
        client.drain()
        regret = client.get_regret(args.model)
        print(f"views={args.views} clicks={clicks} decisions={regret.decisions} "
              f"rewards_received={regret.rewards_received} pending={regret.pending}")
        print(f"cumulative regret {regret.cumulative_regret:.2f} "
              f"[{regret.cumulative_regret_lo:.2f}, {regret.cumulative_regret_hi:.2f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
