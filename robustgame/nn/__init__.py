"""Key-free tensor networks (plain ``nn.Module``s) that the registered components wrap."""
