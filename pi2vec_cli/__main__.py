from pi2vec_cli.app import main

main()
