"""What the tests share and are not tests themselves: scene and dataset builders,
stand-in models, CLI checks, and the scripts the tests run in other processes."""
