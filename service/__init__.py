"""Zenoh planner service, message codecs, configuration and the command line."""
