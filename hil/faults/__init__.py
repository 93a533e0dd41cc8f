"""Faults on the bus and in the nodes: specifications, the injector and its bus wrapper.

See :mod:`hil.faults.injector` for what each kind does and :mod:`hil.faults.spec` for the
``--fault`` syntax.
"""

from hil.faults.injector import FaultInjector, InjectingBus, parse_faults
from hil.faults.spec import KINDS, FaultSpec, parse_fault

__all__ = ["KINDS", "FaultInjector", "FaultSpec", "InjectingBus", "parse_fault", "parse_faults"]
