"""The suite's shared helpers (``sitl_support``) sit beside this file: pytest puts this folder on sys.path
for every test below it (its default 'prepend' import mode), so each test folder mirrors the package
tree without being a package itself."""
