"""Model plugins that ship with vatools and register through the public plugin API, like third parties."""
