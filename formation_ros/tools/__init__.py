"""Command-line tools: the ``convoy`` runner and the helpers the bag tools share."""
