from otm.cli import main

main()
