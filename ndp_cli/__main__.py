from ndp_cli.cli import main

main()
