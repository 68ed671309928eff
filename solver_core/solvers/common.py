"""What every graph-based solver does first: discretise, find unserved cars, build car graphs."""

from __future__ import annotations

from dataclasses import dataclass

from solver_core.costtogo import unreachable_reason
from solver_core.discretise import Discretisation
from solver_core.problem import Problem
from solver_core.schedule import UnservedCar
from solver_core.timegraph import CarGraph, build_car_graph


@dataclass
class Prepared:
    """A discretised problem with one graph per plannable car and the unserved cars with reasons."""

    disc: Discretisation
    graphs: list[CarGraph]
    unserved: list[UnservedCar]


def prepare(problem: Problem) -> Prepared:
    """Discretise and build each car's graph; a car that cannot be served is reported, not fatal."""
    disc = Discretisation(problem)
    graphs: list[CarGraph] = []
    unserved: list[UnservedCar] = []
    for setup in disc.cars:
        reason = setup.unserved or unreachable_reason(disc, setup)
        if reason is not None:
            unserved.append(UnservedCar(setup.car.id, reason))
            continue
        graphs.append(build_car_graph(disc, setup))
    return Prepared(disc, graphs, unserved)
