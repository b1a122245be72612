"""Building, publishing and downloading the ExICL Minari datasets.

Importing this package registers the ``file://``, ``http://`` and ``https://``
Minari remotes (see :mod:`exicl_algos.datasets.remote`).
"""

from exicl_algos.datasets.remote import register_remotes

register_remotes()
