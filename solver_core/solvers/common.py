"""What every graph-based solver does first: discretise, find unserved cars, build car graphs."""

from __future__ import annotations

from dataclasses import dataclass

from solver_core.costtogo import unreachable_reason
from solver_core.discretise import CarSetup, Discretisation
from solver_core.problem import Problem
from solver_core.schedule import UnservedCar
from solver_core.timegraph import CarGraph, build_car_graph


@dataclass
class Prepared:
    """A discretised problem with one graph per plannable car and the unserved cars with reasons."""

    disc: Discretisation
    graphs: list[CarGraph]
    unserved: list[UnservedCar]


def split_cars(disc: Discretisation) -> tuple[list[CarSetup], list[UnservedCar]]:
    """The cars that can be planned, and those that cannot with the reason (data, not an error)."""
    setups: list[CarSetup] = []
    unserved: list[UnservedCar] = []
    for setup in disc.cars:
        reason = setup.unserved or unreachable_reason(disc, setup)
        if reason is not None:
            unserved.append(UnservedCar(setup.car.id, reason))
        else:
            setups.append(setup)
    return setups, unserved


def prepare(problem: Problem) -> Prepared:
    """Discretise and build each plannable car's graph; unserved cars are reported, not fatal."""
    disc = Discretisation(problem)
    setups, unserved = split_cars(disc)
    return Prepared(disc, [build_car_graph(disc, s) for s in setups], unserved)
