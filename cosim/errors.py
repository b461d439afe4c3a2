"""The errors of the library, as data: what was wrong (instance, parameter, value) and why.

Each error's ``str()`` is one line that names the value and what is allowed, in the
library's terms (``controller.Ts``, ``stop time``); a caller that speaks of its own
inputs (the CLI's ``--set``, a sweep table, an SSP loader) phrases it from the fields.
"""

from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """Bad input: nothing has run.

    Parameters
    ----------
    message : str
        One line naming the value and what is allowed.
    instance : str, optional
        The component concerned (``"controller"``), if one is.
    parameter : str, optional
        Its parameter (``"Ts"``), or the configuration field (``"dt"``).
    value : object, optional
        The value rejected, as given.
    reason : str, optional
        Why, without the name and value (``"it must be a finite number > 0"``).
    """

    def __init__(
        self,
        message: str,
        *,
        instance: str | None = None,
        parameter: str | None = None,
        value: object = None,
        reason: str | None = None,
    ) -> None:
        super().__init__(message)
        self.instance = instance
        self.parameter = parameter
        self.value = value
        self.reason = reason

    @property
    def target(self) -> str | None:
        """``"instance.parameter"``, ``"parameter"``, or None."""
        if self.parameter is None:
            return self.instance
        return self.parameter if self.instance is None else f"{self.instance}.{self.parameter}"
