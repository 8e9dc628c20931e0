"""Network emulation in user space: loss models, profiles and the loss-injecting relay."""
