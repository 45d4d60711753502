"""tiltdem: a fast discrete-element study of a tilted granular monolayer emptied one sphere at a time."""

from .contact.parameters import ContactCoefficients, ContactLaw
from .engine.scene import Contacts, Scene

__version__ = "0.2.0"

__all__ = ["ContactLaw", "ContactCoefficients", "Scene", "Contacts", "__version__"]
