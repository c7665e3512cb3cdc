from abstractor.cli.main import main

main()
