"""The missions shipped with groupplan (the files of the repository's ``problems/`` folder).

    import groupplan as gp
    mission = gp.missions.load("paper_tunnel")
    gp.missions.names()   # ['gather_spread', 'obstacle_field', 'paper_tunnel', 's_bend', 'swarm_100k']

They are installed with the package, so the examples work from a wheel.
"""

from importlib import resources

from ..errors import InputError

__all__ = ["names", "load", "path"]


def names():
    """Names of the shipped missions."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def path(name):
    """The path of a shipped mission's problem file."""
    if name not in names():
        raise InputError(f"unknown mission {name!r}; shipped: {', '.join(names())}")
    return resources.files(__name__).joinpath(f"{name}.toml")


def load(name):
    """A shipped mission, validated (:func:`groupplan.load_problem`)."""
    from ..problem import load_problem

    with resources.as_file(path(name)) as p:
        return load_problem(p)
