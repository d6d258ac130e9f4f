"""``python -m study`` runs the acstudy command line."""

from study.cli import main

main()
