"""The commands of the ``ros2`` CLI: each module registers one command and its verbs."""
