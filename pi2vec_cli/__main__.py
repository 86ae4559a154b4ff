from pi2vec_cli.app import app

app()
