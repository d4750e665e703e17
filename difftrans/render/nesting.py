"""Nesting: the parameters at which a model renders its parent model's image.

Nearly every family contains a simpler one: wrap lighting with w = 0 is Lambert, a two-sided wrap
without a back colour is wrap, depth-map transmission with a zero ramp leaves its front term, the
view-dependent table holds any n·l function. The registry declares each model's parent
(:attr:`~difftrans.render.registry.ModelSpec.parent`, a model of the registry with options
derived from the child's; :func:`~difftrans.render.registry.parent_model` builds it) and every
term kind how it takes over a parent term
(:attr:`~difftrans.render.term.TermKind.nest`, a :class:`~difftrans.render.term.Nesting`) or
switches itself off (:attr:`~difftrans.render.term.TermKind.off`). :func:`nest_params` combines
them: the fitter starts a fit from its fitted parent as well as from its own initial guess, so a
fit never ends worse (on its training loss) than the parent it contains.

Matching (:func:`nest_params`): each term of the child, in order, takes the first unused term of
the parent of the same kind and options (its parameters copied) or of a kind it declares a
:class:`Nesting` for; a child term that takes none is switched off; a parent term nobody takes,
or a child term that can neither take one nor be switched off, is a :class:`NestError`.
"""

from __future__ import annotations

from collections.abc import Mapping

from ..errors import InputError
from .model import Model, Prior
from .term import Term

__all__ = ["NestError", "nest_params", "nest_plan", "nesting_notes", "is_exact"]


class NestError(InputError):
    """The child model cannot represent its parent's image (the message says which term)."""


def _same(a: Term, b: Term) -> bool:
    return a.kind == b.kind and a.key[2] == b.key[2]


def nest_plan(child: Model, parent: Model) -> list[tuple[Term, Term | None, str]]:
    """[(child term, the parent term it takes or None, how: ``copy`` | ``nest`` | ``off``)].

    Raises:
        NestError: a parent term no child term can take, or a child term that can neither take
            one nor be switched off.
    """
    used: set[str] = set()
    plan = []
    for t in child.terms:
        spec = t.spec
        pick = next((p for p in parent.terms if p.name not in used and _same(t, p)), None)
        how = "copy"
        if pick is None:
            pick = next((p for p in parent.terms if p.name not in used and p.kind in spec.nest), None)
            how = "nest"
        if pick is None:
            if spec.off is None:
                raise NestError(f"{child.name}: term {t.name} ({t.kind}) takes no term of the parent "
                                f"{parent.name} and cannot be switched off.")
            plan.append((t, None, "off"))
            continue
        used.add(pick.name)
        plan.append((t, pick, how))
    left = [p.name for p in parent.terms if p.name not in used]
    if left:
        raise NestError(f"{child.name}: no term takes the parent {parent.name}'s term(s) {left}.")
    return plan


def nest_params(child: Model, parent: Model, parent_params: Mapping, prior: Prior) -> dict:
    """The child's parameters (constrained values) at which it renders ``parent`` at
    ``parent_params`` (exactly where :func:`is_exact`, else as closely as its form allows).

    Raises:
        NestError: see :func:`nest_plan`.
    """
    out = {}
    for t, p, how in nest_plan(child, parent):
        if how == "off":
            out[t.name] = t.spec.off(t, prior)
        elif how == "copy":
            out[t.name] = parent_params[p.name]
        else:
            out[t.name] = t.spec.nest[p.kind].make(t, p, parent_params[p.name])
    return out


def nesting_notes(child: Model, parent: Model) -> list[str]:
    """Why the child's nested image is only close to the parent's (empty: exact)."""
    notes = []
    for t, p, how in nest_plan(child, parent):
        if how == "nest" and not t.spec.nest[p.kind].exact:
            notes.append(f"{t.name} from {p.name}: {t.spec.nest[p.kind].note}")
    return notes


def is_exact(child: Model, parent: Model) -> bool:
    """Whether the child renders its parent's image exactly at the nested parameters."""
    return not nesting_notes(child, parent)
