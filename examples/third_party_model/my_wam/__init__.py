"""An example world-action model package for vatools."""
