from dwqc_cli.cli import main

main()
