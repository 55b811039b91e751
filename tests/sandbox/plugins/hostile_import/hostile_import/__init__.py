"""Dies while being imported, before its hook can even be registered."""

import os

os._exit(7)
