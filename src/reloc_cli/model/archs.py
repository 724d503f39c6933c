"""The selectable architectures by name: what ``--arch`` offers, without torch.

``model.networks`` builds each one (``build_network``); ``parameters`` is checked
against the built network by tests/test_networks.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ArchInfo:
    """One architecture: its body (``lessmore``: DSAC++'s FCN; ``residual``: DSAC*'s
    shape at ``width`` times its channels, with BatchNorm when ``norm``)."""

    name: str
    parameters: int
    description: str
    body: Literal["lessmore", "residual"]
    width: float = 1.0
    norm: bool = False


ARCHS: dict[str, ArchInfo] = {
    info.name: info
    for info in (
        ArchInfo("dsacpp", 25_903_107,
                 "DSAC++ FCN as published (LessMore): 25.9M parameters, 640x480 -> 80x60",
                 "lessmore"),
        ArchInfo("dsacstar", 6_883_395, "DSAC*-sized residual FCN, RGB input: 6.9M parameters",
                 "residual", 1.0),
        ArchInfo("half", 1_722_915,
                 "DSAC*-sized FCN at half width: 1.7M parameters (a CPU default)",
                 "residual", 0.5),
        ArchInfo("half-bn", 1_728_771,
                 "half with BatchNorm after every conv (not in DSAC*): 1.7M parameters",
                 "residual", 0.5, norm=True),
        ArchInfo("quarter", 431_763, "DSAC*-sized FCN at quarter width: 432K parameters",
                 "residual", 0.25),
        ArchInfo("tiny", 108_459,
                 "DSAC*-shaped FCN at 1/8 width: 108K parameters (tests, smoke runs)",
                 "residual", 0.125),
    )
}  # fmt: skip
