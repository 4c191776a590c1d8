"""Shipped structure specs (YAML), found through importlib.resources."""
