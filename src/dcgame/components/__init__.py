"""Step components: observer banks, detector rules, control laws, input excitations, metrics.

Each component is one module holding its parameters (a frozen dataclass on
:class:`~dcgame.components.base.Component`), its numpy reference and its compiled form.
"""

from .base import KINDS, Component, build_component, component_class, component_names, component_params

__all__ = ["KINDS", "Component", "build_component", "component_class", "component_names", "component_params"]
