from colonmatch.cli import main

main()
