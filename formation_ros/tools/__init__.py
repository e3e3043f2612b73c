"""Aliases of modules that moved to :mod:`formation_ros.convoy` (they go with the redesign's
last commit), and ``series`` until it moves too."""
