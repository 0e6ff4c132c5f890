"""Sub-commands of the ``sinav`` command line."""
