from pointglip_data.cli.main import entry

entry()
