"""``python -m study`` runs the acstudy command line."""

from study.console import main

main()
