"""One schema for everything a user writes or a message carries.

Every field — its type, unit, default, bounds and doc — is declared once, as a msgspec Struct:
:mod:`roverbed.schema.mission` (scenario and mission files, the onboard settings a plan carries).
:func:`convert` validates parsed TOML or JSON against a schema type with errors that name the field;
:func:`reference` renders the reference docs (``roverbed schema``).
"""

from ._convert import Spec, convert, field, walk_fields
from ._reference import reference

__all__ = ["Spec", "convert", "field", "walk_fields", "reference"]
