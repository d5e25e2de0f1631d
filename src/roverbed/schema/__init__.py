"""One schema for everything a user writes or a message carries.

Every field — its type, unit, default, bounds and doc — is declared once, as a msgspec Struct:
:mod:`roverbed.schema.mission` (scenario and mission files, the onboard settings a plan carries),
:mod:`roverbed.schema.room` (room files), :mod:`roverbed.schema.messages` (the fleet's messages).
:func:`convert` validates parsed TOML or JSON against a schema type with errors that name the field;
:func:`reference` renders the reference docs (``roverbed schema``).
"""

from ._convert import Spec, convert, field, translate, walk_fields
from ._reference import DOCUMENTS, reference, reference_of

__all__ = ["Spec", "convert", "field", "translate", "walk_fields", "reference", "reference_of", "DOCUMENTS"]
