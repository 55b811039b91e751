"""cloudapc: vendors of advanced process control compete to control an industrial process.

The layout follows the roles of ``DESIGN.md``: ``model`` (plant models), ``protocol`` (what a
vendor sees), ``sdk`` (vendor building blocks), ``site`` (local PI, safety layer, gateway),
``selector`` (indices and policy), ``market`` (plugins and sessions), ``runtime`` (the loop),
``scenarios``, ``report`` and ``cli``.
"""

__version__ = "0.1.0"
