"""Localisation from scans, the road graph and routes, and the topology-map renderer."""
