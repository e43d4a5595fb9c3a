"""What every contract check shares: how a component is built, and how a failure is reported."""

from __future__ import annotations

import contextlib
import functools
import re
import threading
from typing import Any, Callable, Iterator, TypeVar

import torch

from robustgame.registry import make

__all__ = ["Check", "guarded"]

_current = threading.local()
T = TypeVar("T", bound=Callable[..., None])


def guarded(check: T) -> T:
    """Turn an unexpected exception inside a check into an ``AssertionError`` that names the
    component and the step it happened in (the original stays attached as its cause)."""

    @functools.wraps(check)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        _current.check = None
        try:
            check(*args, **kwargs)
        except AssertionError:
            raise
        except Exception as exc:
            c = getattr(_current, "check", None)
            where = f"{c.where}{f' [{c.step}]' if c.step else ''}" if c is not None else check.__name__
            raise AssertionError(f"{where}: raised {type(exc).__name__}: {exc}") from exc

    return wrapper  # type: ignore[return-value]


class Check:
    """One contract check of one component: builds it and raises ``AssertionError`` that names it.

    Args:
        kind: the registry kind (``"forecaster"``, ...).
        component: a registered name, or a class/factory called with the same keyword arguments.
        defaults: keyword arguments every build gets (the caller's override them).
    """

    def __init__(self, kind: str, component: str | Callable[..., Any], defaults: dict[str, Any]) -> None:
        self.kind, self.component, self.defaults = kind, component, dict(defaults)
        label = repr(component) if isinstance(component, str) else getattr(component, "__name__", repr(component))
        self.where = f"check_{kind}({label})"
        #: the check being run, named in failure messages
        self.step = ""
        _current.check = self

    def build_raw(self, **overrides: Any) -> Any:
        """The component built with the defaults and ``overrides``; its errors pass through."""
        kw = {**self.defaults, **overrides}
        if isinstance(self.component, str):
            return make(self.kind, self.component, **kw)
        return self.component(**kw)

    def build(self, **overrides: Any) -> Any:
        """Like :meth:`build_raw`, but an error building it is a check failure."""
        try:
            return self.build_raw(**overrides)
        except Exception as exc:
            self.fail(f"could not be built with {sorted({**self.defaults, **overrides})}: "
                      f"{type(exc).__name__}: {exc}")

    def fail(self, what: str) -> None:
        step = f" [{self.step}]" if self.step else ""
        raise AssertionError(f"{self.where}{step}: {what}")

    def require(self, condition: Any, what: str) -> None:
        if not bool(condition):
            self.fail(what)

    def close(self, actual: torch.Tensor, expected: torch.Tensor, what: str, rtol: float | None = None,
              atol: float | None = None) -> None:
        try:
            torch.testing.assert_close(actual, expected, rtol=rtol, atol=atol)
        except AssertionError as exc:
            self.fail(f"{what}: {exc}")

    @contextlib.contextmanager
    def raises(self, errors: type | tuple[type, ...], what: str, match: str | None = None) -> Iterator[None]:
        """The block must raise one of ``errors`` (with a message matching ``match``)."""
        errors = errors if isinstance(errors, tuple) else (errors,)
        names = " or ".join(e.__name__ for e in errors)
        problem = f"should raise {names}, raised nothing"
        try:
            yield
        except errors as exc:
            if match is None or re.search(match, str(exc)):
                return
            problem = f"raised {type(exc).__name__} as it should, but its message {str(exc)!r} does not match {match!r}"
        except Exception as exc:
            problem = f"should raise {names}, raised {type(exc).__name__}: {exc}"
        self.fail(f"{what}: {problem}")  # outside the except: no chained traceback

    def section(self, step: str) -> "Check":
        self.step = step
        return self


def generator(seed: int = 0) -> torch.Generator:
    """A local generator, so a check never moves the caller's global seed."""
    return torch.Generator().manual_seed(seed)


def same_init(c: Check, seed: int = 1234) -> bool:
    """Whether two builds after ``torch.manual_seed(seed)`` have equal state (the caller's RNG is kept)."""
    states = []
    for _ in range(2):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            states.append(c.build().state_dict())
    a, b = states
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def randomise(module: torch.nn.Module, scale: float = 3.0, seed: int = 7) -> None:
    """Large random weights (the parameters' values, not their shapes, change)."""
    gen = generator(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=torch.float64).to(p.dtype))
