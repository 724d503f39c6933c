"""Scene coordinate networks (output stride 8): ``archs`` names them, ``networks`` builds them."""
