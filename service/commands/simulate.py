"""``spinfit simulate``: a scenario through the independent simulator, into a recording."""

from __future__ import annotations

from replay.scenario_file import load_scenario, write_simulation

NAME = "simulate"
HELP = "simulate a scenario (JSON) and write the flight as an MCAP recording"


def add_arguments(p):
    p.add_argument("scenario", help="scenario file (the shape of recordings/scenarios/table1.json)")
    p.add_argument("-o", "--output", required=True, help="recording to write (.mcap)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--noisy", action="store_true",
                   help="use the scenario's noisy_variant_sigma instead of noise_sigma")


def run(args) -> int:
    scenario = load_scenario(args.scenario)
    sim = scenario.run(seed=args.seed, noisy=args.noisy)
    write_simulation(args.output, scenario, sim, args.noisy)
    print(f"wrote {args.output}: {sim.t.size} IMU samples over {sim.t[-1] - sim.t[0]:.3f} s, "
          f"effects: {', '.join(scenario.effects) or 'none'}")
    return 0
