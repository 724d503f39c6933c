from reloc_cli.cli.app import main

main()
