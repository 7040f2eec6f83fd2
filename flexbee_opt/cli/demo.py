"""``flexbee demo``: the main job a new user runs first; it writes its plots and tables to --out."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from ..dynamics import FlexbeeModel
from ..params import FlexbeeParams
from ..plant import Plant


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="hover allocation, a short simulation and nozzle-shape plots")
    parser.add_argument("--params", type=Path, help="vehicle parameters (TOML); defaults to the paper's vehicle")
    parser.add_argument("--out", type=Path, default=Path("flexbee-demo"), help="output folder (default flexbee-demo)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..plotting.vehicle import plot_nozzle_shapes

    params = FlexbeeParams.from_toml(args.params) if args.params else FlexbeeParams()
    args.out.mkdir(parents=True, exist_ok=True)
    model = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True)
    plant = Plant(model)
    plant.reset(model.hover_state(position=(0.0, 0.0, 1.0)))
    for _ in range(100):
        x = plant.step(model.hover_input(), 0.01)
    drift = np.linalg.norm(x[0:3] - [0.0, 0.0, 1.0])
    print(f"hover: 4 x {params.hover_thrust:.3f} N straight down the nozzles; "
          f"position drift after 1 s in the plant: {drift:.2e} m")

    bend = math.radians(30)
    inward = [psi + math.pi for psi in params.nozzle_azimuths]
    cases = [
        ("hover", [0.0] * 4, [0.0] * 4, [params.hover_thrust] * 4),
        ("grasp shape: 30 deg, exits inward", [bend] * 4, inward, [params.hover_thrust] * 4),
    ]
    figure = args.out / "nozzle_shapes.png"
    plot_nozzle_shapes(params, cases, figure)
    print(f"wrote {figure}")
    return 0
