"""``sinav`` sub-commands that run the offline benchmark (registered by name in service.cli)."""
